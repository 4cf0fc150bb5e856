"""``study`` and ``criterion`` on real Dask clusters with the real FMUs: a small study on the
command's own 2-worker LocalCluster with a failing case, an interrupted study that resumes,
``--scheduler`` against a cluster this module starts, the criterion solver on a short case.

The cases are short (one car, one girder, two modes, 20 m lead-in: 1.8 s simulated at
110 km/h, about 0.3-1 s each on a warm worker) so that the module stays within its time
budget; the full studies are benchmarks, not tests.
"""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from maglev import config
from orchestrator.studies import cases as studies
from orchestrator.studies.criterion import solve
from orchestrator.studies.plan import case_key, plan, project_version

SHORT = """
[study]
seeds = 1                # these tests check the machinery on one roughness profile
[train]
cars = 1
[guideway]
girders = 1
lead_in_m = 20
lead_out_m = 2
modes_per_span = 2
"""


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True,
                          text=True, timeout=timeout)


def rows(folder: Path) -> list[dict]:
    with open(folder / "results.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of one worker process on 127.0.0.1 that this module starts and stops;
    the tests submit to it with ``--scheduler`` (one worker: a cold worker costs 5-8 s of
    imports and FMU loading, and the probes of the criterion run one at a time anyway)."""
    from distributed import LocalCluster
    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address="127.0.0.1:0")
    yield c
    c.close()


def test_plan_is_data_keys_dedupe_and_seeds():
    """The tables resolve to one case per series, x value and seed; a configuration that two
    studies share has one key; the key changes with any configuration value."""
    base = config.load(None, [])
    v = project_version()
    speed = plan("speed", base, version=v)
    t = studies.STUDIES["speed"]
    assert len(speed) == len(t["series"]) * len(t["x_values"])
    rough = plan("roughness", base, version=v)
    # "deflection and roughness" of Fig. 6 is "normal" of Fig. 7: the same cases, once
    assert len({c["key"] for c in speed} & {c["key"] for c in rough}) == len(t["x_values"])
    mc = plan("speed", base, {"speed": {"x_values": [110]}}, seeds=3, version=v)
    assert [c["seed"] for c in mc] == [1, 2, 3] * 3
    # deflection only (no roughness) is one run for the three seeds, the other two series 3 each
    defl = {c["key"] for c in mc if c["config"]["roughness"]["level"] == "none"}
    assert len(defl) == 1 and len({c["key"] for c in mc}) == 7
    c0 = mc[0]["config"]
    assert case_key(c0, "cosim", v) != case_key(c0, "reference", v) != case_key(c0, "cosim", v + "x")
    assert {n for n, _ in studies.resolve("all")} == set(studies.ALL) and "controllers" not in studies.ALL


def test_seeds_from_the_configuration(tmp_path):
    """``[study] seeds`` (default 4) sets the realisations of ``study`` and ``criterion`` when
    ``--seeds`` is not given, ``--set study.seeds=N`` overrides it; N seeds are
    ``roughness.seed`` and the next N - 1 (``--seeds 1``: the configured profile alone); each
    seed is its own case (its own key), the deflection-only case one for all."""
    from orchestrator.studies.plan import default_seeds, load_config, seed_list

    assert config.STUDY_SCHEMA["seeds"][0] == 4 and default_seeds(None, []) == 4
    cfg = tmp_path / "c.toml"
    cfg.write_text("[roughness]\nseed = 7\n[study]\nseeds = 2\n[study.speed]\nx_values = [110]\n")
    assert default_seeds(cfg, []) == 2
    assert default_seeds(cfg, ["study.seeds=3", "train.cars=1"]) == 3
    base, over = load_config(cfg, ["study.seeds=3", "train.cars=1"])
    assert over == {"speed": {"x_values": [110]}} and "study" not in base
    assert base["train"]["cars"] == 1 and base["roughness"]["seed"] == 7
    assert seed_list(base, None) == seed_list(base, 1) == [7]
    assert seed_list(base, 3) == [7, 8, 9]
    v = project_version()
    cases = plan("speed", base, over, seeds=default_seeds(cfg, []), version=v)
    assert [c["seed"] for c in cases] == [7, 8] * 3
    assert len({c["key"] for c in cases}) == 5       # 2 + 2 seeds, deflection only once
    # the seed is part of the key: seed 7 of a 2-seed study is the 1-seed study's case
    one = plan("speed", base, over, seeds=1, version=v)
    assert {c["key"] for c in one} <= {c["key"] for c in cases}
    assert len({c["key"] for c in one}) == 3


@pytest.mark.parametrize("body, sets, name", [
    ("[study]\nseeds = 0\n", [], "study.seeds = 0 is out of range; allowed [1, 1000]"),
    ("[study]\nseeds = 1001\n", [], "study.seeds = 1001 is out of range; allowed [1, 1000]"),
    ("[study]\nseeds = 2.5\n", [], "study.seeds must be an integer"),
    ("[study]\nseed = 2\n", [], "unknown configuration key study.seed in c.toml"),
    ("", ["study.seeds=-1"], "study.seeds = -1 is out of range; allowed [1, 1000]"),
    ("[roughness]\nseed = 2147483647\n", ["study.seeds=2"], "--seeds 2 from roughness.seed"),
])
def test_bad_seeds_in_the_configuration_exit_2(tmp_path, capsys, body, sets, name):
    from orchestrator.cli import main
    cfg = tmp_path / "c.toml"
    cfg.write_text(body)
    for command in (["study", "speed"], ["criterion", "--max-gap-mm", "4", "--speed-kmh", "110"]):
        args = [*command, str(cfg), *sum((["--set", s] for s in sets), []),
                "--out", str(tmp_path / "o")]
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and name in err, err
        assert not (tmp_path / "o").exists()


def test_bad_study_input_is_one_line_exit_2(tmp_path, capsys):
    from orchestrator.cli import main
    cfg = tmp_path / "c.toml"
    cfg.write_text("[study.speed]\nx_values = [60]\nspeed = 3\n")
    for args, name in ((["study", "nope"], "NAME"), (["study", "speed", str(cfg)], "study.speed.speed"),
                       (["study", "speed", "--seeds", "0"], "--seeds"),
                       (["study", "speed", "--set", "train.speed_kmh=900"], "train.speed_kmh"),
                       (["criterion", "--max-gap-mm", "-1", "--speed-kmh", "110"], "--max-gap-mm")):
        assert main([*args, "--out", str(tmp_path / "o")]) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and name in err, err


SIX = SHORT + """
[study.speed]
x_values = [110]
series = [{ label = "both", set = {} },
          { label = "rigid", set = { "guideway.rigid" = true } },
          { label = "0.5 %", set = { "guideway.damping_ratio" = 0.005 } },
          { label = "5 %", set = { "guideway.damping_ratio" = 0.05 } },
          { label = "DR 3000", set = { "guideway.deflection_ratio" = 3000 } },
          { label = "too soft", set = { "guideway.deflection_ratio" = 100 } }]
"""


def _on_disk(out: Path) -> dict:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*/summary.json")}


def test_study_interrupted_resumes_on_a_two_worker_local_cluster(fmus, cluster, tmp_path):
    """Six short cases, one of which fails (a girder far too soft, DR 100 at 110 km/h: a
    magnet touches the rail; DR 150 opens the gap beyond twice the nominal instead, a failed
    case, at the calibration of the mean over seeds 1-4).

    First with ``--scheduler`` on this module's cluster (the FMU bytes shipped to each worker
    once): its process gets SIGTERM once two cases are on disk; it exits 130 with one line and
    the finished cases stay. Then the same command on its own LocalCluster of 2 worker
    processes: it computes only the missing cases and leaves the finished files untouched,
    records the contact (status contact: a result, not a failure) with its message and
    finishes the others, writes one row and one summary.json per case, the figure and the
    report, and exits 0 (every case computed), with no traceback from the workers' exit."""
    cfg = tmp_path / "six.toml"
    cfg.write_text(SIX)
    out = tmp_path / "out"
    args = ["study", "speed", str(cfg), "--fmus", str(fmus["vehicle"].parent), "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", *args, "--scheduler",
                             cluster.scheduler_address], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while len(_on_disk(out) if (out / "cases").is_dir() else {}) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert len(stderr.strip().splitlines()) == 1 and stderr.startswith("interrupted by SIGTERM: "), stderr
    before = _on_disk(out)
    assert 2 <= len(before) < 6, "the study finished before the interrupt: nothing to resume"
    # the workers got the FMUs once each, into their own folder, not the test's
    from distributed import Client
    with Client(cluster) as client:
        shipped = client.run(lambda dask_worker: sorted(
            p.name for p in Path(dask_worker.local_directory).glob("maglev-fmus-*/*.fmu")))
    assert len(shipped) == 1 and all(v == sorted(f.name for f in fmus.values())
                                     for v in shipped.values()), shipped

    p = run_cli(*args, "--workers", "2")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "LocalCluster of 2 worker processes" in p.stdout and "dashboard http" in p.stdout
    assert f"6 cases: {len(before)} on disk, {6 - len(before)} to compute" in p.stdout
    assert "Traceback" not in p.stderr, p.stderr
    after = _on_disk(out)
    assert len(after) == 6 and all(after[k] == t for k, t in before.items())
    r = {x["series"]: x for x in rows(out)}
    assert [r[k]["status"] for k in ("both", "rigid", "0.5 %", "5 %", "DR 3000")] == ["ok"] * 5
    assert r["too soft"]["status"] == "contact" and "touched the rail" in r["too soft"]["message"]
    # a flexible girder adds to the rigid track's gap at 110 km/h (3.69 mm against 2.24 mm
    # measured), a stiffer one less
    g = {k: float(v["airgap_max_mm"]) for k, v in r.items() if v["status"] == "ok"}
    assert g["both"] > g["DR 3000"] > g["rigid"] > 0.5
    assert r["rigid"]["dmf_max"] == ""                            # no DMF on rigid ground
    for x in r.values():
        s = json.loads((out / "cases" / x["key"] / "summary.json").read_text())
        assert s["key"] == x["key"] and s["status"] == x["status"]
        assert float(x["config.train.speed_kmh"]) == s["config"]["train"]["speed_kmh"]
    assert (out / "fig6.png").stat().st_size > 10_000
    assert "Cases that ended in contact" in (out / "report.md").read_text()


def test_solve_closed_form():
    """g(DR) = 4 mm x 2000 / DR: the root of g = 4 mm is DR 2000; the answer is within the
    limit, its lower end beyond it, within 1 % of each other."""
    sol = solve(lambda dr: 4.0 * 2000.0 / dr, 4.0, 1000.0, 3000.0)
    assert 2000.0 <= sol["dr"] <= 2000.0 * 1.01 and sol["dr_lo"] < 2000.0
    assert sol["dr"] / sol["dr_lo"] <= 1.01 and len(sol["probes"]) <= 12
    # the bracket widens when the limit lies outside it
    sol = solve(lambda dr: 4.0 * 6000.0 / dr, 4.0, 1000.0, 3000.0)
    assert 6000.0 <= sol["dr"] <= 6060.0


@pytest.mark.slow          # 6 probes in sequence: 7.5-29 s measured on the shared machine
def test_criterion_on_a_short_real_case(fmus, cluster, tmp_path):
    """The criterion on the short case at 110 km/h (--scheduler): the DR it prints keeps the
    max gap within the limit, 1 % less does not (both measured by its probes), and an
    independent co-simulation in this process at that DR gives the probe's gap (the same
    deterministic run: 1e-9)."""
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    out = tmp_path / "crit"
    limit = 3.4
    p = run_cli("criterion", str(cfg), "--max-gap-mm", str(limit), "--speed-kmh", "110",
                "--scheduler", cluster.scheduler_address, "--fmus", str(fmus["vehicle"].parent),
                "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    r = json.loads((out / "criterion.json").read_text())
    dr, lo = r["deflection_ratio"], r["deflection_ratio_lower"]
    assert "smallest deflection ratio" in p.stdout and f"DR {dr:.0f}" in p.stdout
    assert dr / lo <= 1.01
    gaps = {q["deflection_ratio"]: q["airgap_max_mm"] for q in r["probes"]}
    assert gaps[dr] <= limit < gaps[lo]
    # EI = P L^2 DR / 48 with P = 359 kN, L = 25 m
    assert r["EI_N_m2"] == pytest.approx(359e3 * 25.0 ** 2 * dr / 48.0, rel=1e-12)
    from maglev import scenario
    from orchestrator.cosim.run import cosimulate
    from maglev.metrics import max_gap
    c = config.load(cfg, [f"guideway.deflection_ratio={dr!r}", "train.speed_kmh=110.0"],
                    own_tables=("study",))
    sc = scenario.build(c)
    res, _, _ = cosimulate(sc, fmus=fmus)
    assert 1e3 * max_gap(sc, res) == pytest.approx(gaps[dr], rel=1e-9)
    assert r["first_frequency_hz"] == pytest.approx(sc.line.modes.frequencies_hz[0], rel=1e-12)


def test_monte_carlo_aggregate_mean_and_band():
    """Four seeds with max gaps 1, 2, 3, 4 mm (one failed seed left out of the statistics): the
    mean is 2.5 mm and the 95 % band the 2.5 / 97.5 percentiles by linear interpolation
    between order statistics, 1 + 0.025 x 3 = 1.075 and 4 - 0.075 = 3.925 mm."""
    from orchestrator.studies.store import aggregate
    rows = [{"study": "s", "series": "a", "x": 110, "seed": i + 1, "status": "ok",
             "airgap_max_mm": g, "dmf_max": 1.0} for i, g in enumerate([3.0, 1.0, 4.0, 2.0])]
    rows.append({"study": "s", "series": "a", "x": 110, "seed": 5, "status": "failed",
                 "airgap_max_mm": 99.0})
    a = {r["metric"]: r for r in aggregate(rows)}["airgap_max_mm"]
    assert (a["n"], a["n_ok"]) == (5, 4)
    assert a["mean"] == pytest.approx(2.5, abs=1e-12)
    assert (a["band_lo"], a["band_hi"]) == (pytest.approx(1.075, abs=1e-12), pytest.approx(3.925, abs=1e-12))
