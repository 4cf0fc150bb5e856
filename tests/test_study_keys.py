"""Nothing stale: the digest of what decides a result (orchestrator/fmu/keys.py) in every cache
key, the study store's checks of what it serves, the status of a contact, no scratch left.

The studies here are tiny (one car, two girders, two modes, 20 m lead-in) and run the
monolithic reference where the FMUs are not the point; each runs on the command's own
LocalCluster of one worker, in a subprocess with its own TMPDIR.
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from maglev import config
from orchestrator.analysis import stability
from orchestrator.cosim import pilot
from orchestrator.fmu import keys
from orchestrator.studies import plan, session, store, workers

ROOT = Path(__file__).resolve().parents[1]

TINY = """
[study]
seeds = 1                # these tests check the machinery on one roughness profile
[train]
cars = 1
[guideway]
girders = 2
lead_in_m = 20
lead_out_m = 2
modes_per_span = 2
"""


def study_cli(*args, pythonpath=ROOT, tmpdir=None, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    if tmpdir is not None:
        env["TMPDIR"] = str(tmpdir)
    return subprocess.run([sys.executable, "-m", "orchestrator", "study", *map(str, args),
                           "--workers", "1", "--no-progress"], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=pythonpath)   # cwd: first on the path


def rows(folder: Path) -> list[dict]:
    with open(folder / "results.csv") as f:
        return list(csv.DictReader(f))


def stamps(out: Path) -> dict:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*/summary.json")
            if p.is_file()}


# ------------------------------------------------------------------------------- digests
def test_code_digest_covers_the_run_path_and_changes_with_it(tmp_path, monkeypatch):
    """Every orchestrator module a result depends on is in the digest (the step controller,
    the pilot, the connections, the recorder, the workers, the stability check), the command
    line and reports are not; a change to any of them gives a new digest, a change to the
    command line does not; the dependency versions are part of it."""
    names = {p.relative_to(ROOT / "orchestrator").as_posix() for p in keys.code_files()
             if "orchestrator" in p.parts}
    for n in ("cosim/execution.py", "cosim/pilot.py", "cosim/connections.py",
              "cosim/recorder.py", "studies/workers.py", "cosim/master.py", "cosim/system.py",
              "cosim/instances.py", "cosim/run.py", "analysis/stability.py", "fmu/keys.py"):
        assert n in names, n
    assert not any(n.startswith("cli/") for n in names)
    assert all(keys.on_run_path(n) for n in names)
    assert set(keys.dependency_versions()) == {"python", *keys.DEPENDENCIES}
    assert all(keys.dependency_versions()[d] for d in keys.DEPENDENCIES)
    for d in ("maglev", "fmus", "orchestrator"):
        shutil.copytree(ROOT / d, tmp_path / d, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(keys, "ROOT", tmp_path)
    d0 = keys.code_digest()
    assert d0 == keys.code_digest()
    with open(tmp_path / "orchestrator" / "cli" / "__init__.py", "a") as f:
        f.write("\n# the command line decides no number\n")
    assert keys.code_digest() == d0
    for f in ("orchestrator/cosim/execution.py", "orchestrator/cosim/pilot.py", "orchestrator/studies/workers.py",
              "maglev/roughness.py", "fmus/maglev_fmu_slave.py"):
        before = keys.code_digest()
        with open(tmp_path / f, "a") as fh:
            fh.write("\n# changed\n")
        assert keys.code_digest() != before, f


def test_a_case_never_imports_the_modules_left_out_of_the_digest():
    """A co-simulation case (the controlled method, with its loop pilot) and a reference case
    run through the workers' run_case import none of the modules the digest leaves out: what
    those modules do cannot change a case's numbers."""
    code = f"""
import sys
from maglev import config
from orchestrator.fmu import keys
from orchestrator.studies.workers import run_case
cfg = config.load(None, {TINY_SETS!r})
for engine in ("cosim", "reference"):
    r = run_case({{"config": cfg, "engine": engine, "in_process": True}}, None)
    assert r["summary"]["status"] == "ok", r["summary"]
left = [m for m in sys.modules if m.startswith("orchestrator.")
        and not keys.on_run_path(getattr(sys.modules[m], "__file__", "").split("/orchestrator/")[-1])]
print("LEFT", left)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "LEFT []" in p.stdout, p.stdout


TINY_SETS = ["train.cars=1", "guideway.girders=2", "guideway.lead_in_m=20",
             "guideway.lead_out_m=2", "guideway.modes_per_span=2"]


def test_pilot_and_stability_keys_see_constants_fmu_bytes_and_patches(tmp_path, monkeypatch):
    """The loop pilot's key changes with each of its constants, with the bytes of an FMU file
    (rewritten at the same size and modification time, in a new process: the bytes are read
    again) and with a patched maglev constant (and is the old one once the patch is undone);
    the stability check's key changes with the FMU bytes and the code."""
    cfg = config.load(None, TINY_SETS)
    fm = {}
    for n in ("vehicle", "guideway", "controller"):
        fm[n] = tmp_path / f"{n}.fmu"
        fm[n].write_bytes(bytes(range(256)) * 8)

    def pkey():
        return pilot._key(cfg, 0.004, pilot.H0, pilot.WINDOW_S, fm, None, None)

    k0 = pkey()
    assert pkey() == k0
    for name, value in (("PEAK_WINDOW_S", 0.3), ("P_MIN", 0.7), ("P_MAX", 3.0), ("MAX_HALVINGS", 3)):
        with monkeypatch.context() as m:
            m.setattr(pilot, name, value)
            assert pkey() != k0, name
    assert pkey() == k0
    s0 = stability._check_key(cfg, "car-controller", "gauss-seidel", 0.004, fm)
    # the same size and modification time, other bytes: a new process hashes them again
    st = fm["controller"].stat()
    fm["controller"].write_bytes(bytes(reversed(range(256))) * 8)
    os.utime(fm["controller"], ns=(st.st_atime_ns, st.st_mtime_ns))
    keys._files_memo.clear()               # what a new process starts with
    assert pkey() != k0
    assert stability._check_key(cfg, "car-controller", "gauss-seidel", 0.004, fm) != s0
    k1 = pkey()
    # a calibration candidate's constant, set the way run_case sets it
    undo = workers._patched({"maglev.roughness.WAVELENGTH_MAX_M": 77.0})
    try:
        assert keys.patch_state() == {"maglev.roughness.WAVELENGTH_MAX_M": "77.0"}
        assert pkey() != k1
    finally:
        undo()
    assert keys.patch_state() == {} and pkey() == k1
    # the code: a changed digest changes both keys
    monkeypatch.setattr(keys, "code_digest", lambda: "other code")
    assert pkey() != k1
    assert stability._check_key(cfg, "car-controller", "gauss-seidel", 0.004, fm) != s0


def test_loop_pilot_memo_follows_a_patch_in_process():
    """In process (no FMU folder) the pilot's memo is keyed by the patched constants too: a
    calibration candidate that changes the roughness gets its own bound, not the previous
    candidate's (the pilot is measured again: wall time > 0)."""
    cfg = config.load(None, TINY_SETS)
    pilot._memo.clear()
    a = pilot.loop_bound(cfg, fmus=None, rtol=0.004)
    assert a.wall_s > 0
    assert pilot.loop_bound(cfg, fmus=None, rtol=0.004).wall_s == 0.0      # memo
    undo = workers._patched({"maglev.roughness.WAVELENGTH_MAX_M": 60.0})
    try:
        b = pilot.loop_bound(cfg, fmus=None, rtol=0.004)
    finally:
        undo()
    assert b.wall_s > 0
    assert pilot.loop_bound(cfg, fmus=None, rtol=0.004).wall_s == 0.0      # the first again


# ------------------------------------------------------------------------ study resumes
def _copy_project(dest: Path) -> Path:
    for d in ("maglev", "fmus", "orchestrator"):
        shutil.copytree(ROOT / d, dest / d, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def test_study_resumed_recomputes_after_a_code_change_and_nothing_else(tmp_path):
    """A copy of the project runs a one-case study (the reference); run again unchanged it
    computes nothing and leaves the file alone; after a change to the step controller
    (orchestrator/cosim/execution.py, not part of the old key) it computes the case again, with
    the same numbers (a comment changes no number: 1e-12). No study leaves anything in its
    TMPDIR (no dask-scratch-space/)."""
    proj = _copy_project(tmp_path / "proj")
    cfg = tmp_path / "one.toml"
    cfg.write_text(TINY + '[study.speed]\nx_values = [110]\nseries = [{ label = "both", set = {} }]\n')
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    args = ["speed", cfg, "--engine", "reference", "--out", out]
    p = study_cli(*args, pythonpath=proj, tmpdir=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "1 cases: 0 on disk, 1 to compute" in p.stdout
    assert list(tmp.iterdir()) == []
    first, g0 = stamps(out), float(rows(out)[0]["airgap_max_mm"])
    p = study_cli(*args, pythonpath=proj, tmpdir=tmp)
    assert p.returncode == 0 and "1 cases: 1 on disk, 0 to compute" in p.stdout, p.stdout + p.stderr
    assert stamps(out) == first
    with open(proj / "orchestrator" / "cosim" / "execution.py", "a") as f:
        f.write("\n# a change to the step controller\n")
    p = study_cli(*args, pythonpath=proj, tmpdir=tmp)
    assert p.returncode == 0 and "1 cases: 0 on disk, 1 to compute" in p.stdout, p.stdout + p.stderr
    assert set(stamps(out)) != set(first)          # a new key: a new case folder
    assert float(rows(out)[0]["airgap_max_mm"]) == pytest.approx(g0, rel=1e-12)
    assert list(tmp.iterdir()) == []


def _retime_first_entry(fmu: Path) -> None:
    """Other bytes, the same size and modification time, still a valid zip: the DOS time
    of the central directory's first entry changed."""
    st = fmu.stat()
    b = bytearray(fmu.read_bytes())
    i = b.index(b"PK\x01\x02")
    b[i + 12] ^= 0x01                 # the seconds/2 field of the entry's modification time
    fmu.write_bytes(bytes(b))
    os.utime(fmu, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert fmu.stat().st_size == st.st_size and fmu.stat().st_mtime_ns == st.st_mtime_ns


def test_a_replaced_fmu_recomputes_the_case_and_the_loop_pilot(fmus, tmp_path):
    """A one-case co-simulation study on a copy of the FMU folder; after the controller FMU
    is replaced by one of other bytes (at the same size and modification time) the rerun
    computes the case again, and the loop pilot too (a second entry in the pilot's cache in
    the FMU folder); the numbers are the same (the same model: 1e-12). (That an unchanged
    co-simulation case is not computed again: tests/test_study.py, the resumed study.)"""
    folder = tmp_path / "fmus"
    folder.mkdir()
    for p in fmus["vehicle"].parent.iterdir():
        if p.suffix == ".fmu" or p.name.startswith(".maglev-build"):
            shutil.copy2(p, folder / p.name)
    cfg = tmp_path / "one.toml"
    cfg.write_text(TINY + '[study.speed]\nx_values = [110]\nseries = [{ label = "both", set = {} }]\n')
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    args = ["speed", cfg, "--fmus", folder, "--out", out]
    p = study_cli(*args, tmpdir=tmp)
    assert p.returncode == 0 and "1 cases: 0 on disk, 1 to compute" in p.stdout, p.stdout + p.stderr
    g0 = float(rows(out)[0]["airgap_max_mm"])
    s = json.loads(next((out / "cases").glob("*/summary.json")).read_text())
    assert s["fmus_digest"] and s["key"] == rows(out)[0]["key"]
    assert len(json.loads((folder / pilot.CACHE).read_text())) == 1
    _retime_first_entry(folder / fmus["controller"].name)
    p = study_cli(*args, tmpdir=tmp)
    assert p.returncode == 0 and "1 cases: 0 on disk, 1 to compute" in p.stdout, p.stdout + p.stderr
    assert float(rows(out)[0]["airgap_max_mm"]) == pytest.approx(g0, rel=1e-12)
    s1 = json.loads(next((out / "cases").glob("*/summary.json")).read_text())
    assert s1["fmus_digest"] != s["fmus_digest"]
    assert len(json.loads((folder / pilot.CACHE).read_text())) == 2
    assert list(tmp.iterdir()) == []


# ------------------------------------------------------------------------- damaged cases
SIX_X = [100, 110, 120, 130, 140, 150]


def _damage(out: Path, keys_: list) -> dict:
    """Six kinds of damaged summary.json, one per case; the last is a valid summary of
    another case copied in (its key names the other case)."""
    good = {"status": "ok", "message": "", **{m: 1.0 for m in store.METRICS},
            "stability_margins": None}
    kinds = {"list": b"[]", "utf8": b'{"status": "ok", "message": "\xff\xfe"}', "empty": b"{}",
             "status only": b'{"status": "ok"}',
             "abc": json.dumps({**good, "key": keys_[4], "airgap_max_mm": "abc"}).encode(),
             "copied": json.dumps({**good, "key": keys_[0]}).encode()}
    for k, (name, blob) in zip(keys_, kinds.items()):
        d = out / "cases" / k
        d.mkdir(parents=True, exist_ok=True)
        (d / "summary.json").write_bytes(blob)
    return kinds


def test_damaged_case_files_are_recomputed_and_a_folder_in_the_way_refused(tmp_path):
    """Before the first run each of six cases has a damaged summary.json (``[]``, invalid
    UTF-8, ``{}``, ``{"status": "ok"}``, a metric ``"abc"``, a valid summary of another case):
    the study computes all six with no traceback and writes valid ones. Then a folder in
    place of a case's summary.json: refused with its path, exit 2, one line, nothing
    computed (the other cases' files untouched)."""
    cfg = tmp_path / "six.toml"
    cfg.write_text(TINY + f'[study.speed]\nx_values = {SIX_X}\nseries = [{{ label = "both", set = {{}} }}]\n')
    out = tmp_path / "out"
    base, over = plan.load_config(cfg, [])
    ks = [c["key"] for c in plan.plan("speed", base, over, engine="reference")]
    assert len(set(ks)) == 6
    _damage(out, ks)
    args = ["speed", cfg, "--engine", "reference", "--out", out]
    p = study_cli(*args)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "6 cases: 0 on disk, 6 to compute" in p.stdout and "Traceback" not in p.stderr
    for k in ks:
        s = json.loads((out / "cases" / k / "summary.json").read_text())
        assert s["key"] == k and s["status"] == "ok" and isinstance(s["airgap_max_mm"], float)
    assert len(rows(out)) == 6
    before = stamps(out)
    (out / "cases" / ks[2] / "summary.json").unlink()
    (out / "cases" / ks[2] / "summary.json").mkdir()
    p = study_cli(*args)
    assert p.returncode == 2, p.stdout + p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and str(out / "cases" / ks[2] / "summary.json") in err[0], p.stderr
    assert stamps(out) == {k: t for k, t in before.items() if k != ks[2]}


def test_store_serves_only_a_valid_summary_of_its_own_case(tmp_path):
    """The store's checks on their own: each damaged kind is not served, the same valid
    summary is served under its own key only and with the FMU digest expected; a damaged
    energy.csv of a case that keeps one makes the case not done."""
    out = tmp_path / "out"
    ks = [f"{i:016x}" for i in range(6)]
    _damage(out, ks)
    st = store.Store(out)
    assert [st.get(k) for k in ks] == [None] * 6
    good = {"status": "ok", "message": "", **{m: 1.0 for m in store.METRICS}, "key": ks[0]}
    (out / "cases" / ks[0] / "summary.json").write_text(json.dumps(good))
    assert st.get(ks[0])["key"] == ks[0]
    st.expect[ks[0]] = "abc"
    assert st.get(ks[0]) is None                       # computed with other FMU files
    st.expect[ks[0]] = None
    assert st.get(ks[0]) is not None
    contact = {"status": "contact", "message": "car 1 magnet 1 touched the rail", "key": ks[1]}
    (out / "cases" / ks[1] / "summary.json").write_text(json.dumps(contact))
    assert st.get(ks[1])["status"] == "contact"
    s = session.Session(out, need_fmus=False)
    s.store = st                    # (a session makes its store once its cluster is up)
    case = {"key": ks[0], "engine": "reference", "timeseries": ["energy"], "config": {}}
    for blob in (b"", b"time_s,E_K_J\nabc,1\n", b"h\n1,2,3,4,5,6\n1,2,3\n"):
        (out / "cases" / ks[0] / "energy.csv").write_bytes(blob)
        assert s.done(case) is None, blob
    (out / "cases" / ks[0] / "energy.csv").write_text("h\n0,1,2,3,4,5\n0.01,1,2,3,4,5\n")
    assert s.done(case) is not None


# ------------------------------------------------------------------------------ contact
def test_a_contact_only_study_exits_0_and_a_case_not_computed_exits_1(tmp_path):
    """A girder far too soft at 300 km/h: a magnet touches the rail. A study of that case
    alone is a result (exit 0): status contact in results.csv, its own section in report.md,
    a cross in the figure (which a study without an ok case would not have), the count on
    stdout. With a case that cannot be computed (a roughness file that does not exist) the
    study exits 1, that case failed; the contact case is not recomputed (not a failure,
    even with --retry-failed)."""
    soft = '{ label = "too soft", set = { "guideway.deflection_ratio" = 150 } }'
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY + f"[study.speed]\nx_values = [300]\nseries = [{soft}]\n")
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    p = study_cli("speed", cfg, "--engine", "reference", "--out", out, tmpdir=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "0 failed, 1 ended in contact" in p.stdout
    r = rows(out)
    assert [x["status"] for x in r] == ["contact"] and "touched the rail" in r[0]["message"]
    assert float(r[0]["airgap_max_mm"]) > 9.0          # up to the contact: about z_0 = 10 mm
    rep = (out / "report.md").read_text()
    assert "1 cases (0 ok, 1 ended in contact, 0 failed)" in rep
    assert "## Cases that ended in contact" in rep and "## Failed cases" not in rep
    assert (out / "fig6.png").stat().st_size > 10_000
    cfg.write_text(TINY + f"[study.speed]\nx_values = [300]\nseries = [{soft}, "
                   '{ label = "no file", set = { "roughness.file" = "/nonexistent/r.csv" } }]\n')
    p = study_cli("speed", cfg, "--engine", "reference", "--out", out, "--retry-failed", tmpdir=tmp)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "2 cases: 1 on disk, 1 to compute" in p.stdout
    assert {x["series"]: x["status"] for x in rows(out)} == {"too soft": "contact", "no file": "failed"}
    rep = (out / "report.md").read_text()
    assert "## Failed cases" in rep and "/nonexistent/r.csv" in rep
    assert list(tmp.iterdir()) == []


def test_a_gap_opened_beyond_twice_the_nominal_is_a_result_too(tmp_path):
    """A girder of DR 300 at 200 km/h: magnet 1's gap opens beyond twice the nominal gap
    (measured: at t = 0.649 s; the linearised magnet's range ends there). Like a contact it
    is a result of the case (status ``opened``, its metrics up to then, exit 0, its line in
    report.md and on stdout), not a case that could not be computed."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY + "[study.speed]\nx_values = [200]\nseries = ["
                   '{ label = "soft", set = { "guideway.deflection_ratio" = 300, '
                   '"roughness.level" = "none" } }]\n')
    out = tmp_path / "out"
    p = study_cli("speed", cfg, "--engine", "reference", "--out", out)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "0 failed, 1 with a gap opened beyond twice the nominal" in p.stdout, p.stdout
    r = rows(out)
    assert [x["status"] for x in r] == ["opened"], r
    assert "opened beyond twice the nominal gap" in r[0]["message"]
    assert float(r[0]["airgap_max_mm"]) > 9.0          # up to the opening: about z_0 = 10 mm
    rep = (out / "report.md").read_text()
    assert "1 cases (0 ok, 1 with a gap opened beyond twice the nominal, 0 failed)" in rep
    assert "## Failed cases" not in rep and "opened beyond twice the nominal gap" in rep


# ---------------------------------------------------------------------------- interrupt
def test_an_interrupted_study_leaves_nothing_in_tmpdir(fmus, faulty_fmu, tmp_path):
    """SIGINT while the worker is inside a co-simulation case (its FMUs extracted): the
    case's controller FMU sends it to the process group at t = 0.1 s of its run, from inside
    its step (a terminal's Ctrl-C: the command, in a session of its own, its workers, which
    ignore it, and the case's process). Exit 130, no case on disk, and the TMPDIR set for
    the command is empty afterwards (no extracted FMU copies, no dask-scratch-space/, no
    scratch folder of the command)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(TINY + f'[controller]\nkind = "{faulty_fmu}"\n'
                   "[controller.parameters]\nfault = 5\nsignal_target = 2\n"
                   "[study.speed]\nx_values = [40, 50, 60]\n"
                   'series = [{ label = "both", set = {} }]\n')
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
    p = subprocess.run([sys.executable, "-m", "orchestrator", "study", "speed", str(cfg),
                        "--fmus", str(fmus["vehicle"].parent), "--out", str(out),
                        "--workers", "1", "--no-progress"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300, start_new_session=True)
    assert p.returncode == 130, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith(
        "interrupted by SIGINT: 0 of 3 cases are on disk"), p.stderr
    assert list(tmp.iterdir()) == []


def test_a_worker_with_other_code_gives_no_result(tmp_path):
    """A running cluster whose worker has this checkout, and a command whose code differs (a
    copy with a changed step controller): the case is not stored as a result of the
    command's code (status error, the two digests in the message, exit 1)."""
    from distributed import LocalCluster
    proj = _copy_project(tmp_path / "proj")
    with open(proj / "orchestrator" / "cosim" / "execution.py", "a") as f:
        f.write("\n# another checkout\n")
    cfg = tmp_path / "one.toml"
    cfg.write_text(TINY + '[study.speed]\nx_values = [300]\nseries = [{ label = "both", set = {} }]\n')
    out = tmp_path / "out"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, local_directory=str(tmp_path / "scratch")) as cluster:
        env = dict(os.environ, PYTHONPATH=str(proj))
        p = subprocess.run([sys.executable, "-m", "orchestrator", "study", "speed", str(cfg),
                            "--engine", "reference", "--out", str(out), "--no-progress",
                            "--scheduler", cluster.scheduler_address], cwd=proj, env=env,
                           capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stdout + p.stderr
    r = rows(out)
    assert r[0]["status"] == "error" and "are not those this case is keyed by" in r[0]["message"]


@pytest.mark.parametrize("table,key", [("guideway", "table"), ("guideway", "modes_file"),
                                       ("roughness", "file")])
def test_case_key_follows_the_bytes_of_the_data_files(tmp_path, table, key):
    """An edited girder table, modes file or roughness file at the same path is a new case:
    the stored one is never served for it."""
    from maglev import config as mconfig
    from orchestrator.studies.plan import case_key
    f = tmp_path / "data.csv"
    f.write_text("a,b\n1,2\n")
    cfg = mconfig.defaults()
    cfg[table][key] = str(f)
    k1 = case_key(cfg, "cosim", "v")
    assert case_key(cfg, "cosim", "v") == k1
    f.write_text("a,b\n1,3\n")
    os.utime(f, ns=(f.stat().st_atime_ns, f.stat().st_mtime_ns + 1_000_000))
    assert case_key(cfg, "cosim", "v") != k1
