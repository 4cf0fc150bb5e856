"""``study``, ``criterion`` and ``compare-controllers`` under bad options, interrupts, odd
schedulers and unwritable or full output folders (issue 19, items 5, 9 and 11).

Every refusal is exit 2 with one line naming the option and nothing created at ``--out``; an
interrupt is exit 130 with one line, no traceback, and keeps the cases finished; a full disk
is exit 1 with one line and leaves no temporary file. The studies are tiny (one car, one
girder, two modes, 20 m lead-in: 0.3-3 s a case) and the signals are sent at a moment the test
observes (a worker process exists, a case is on disk), never after a fixed delay.
"""

import contextlib
import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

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

#: three short cases; title and metrics overridden (they do not change the case keys)
TITLED = SHORT + """
[study.speed]
title = "Tiny study: three speeds"
metrics = ["airgap_max_mm", "current_peak_A"]
x_values = [110, 100, 90]
series = [{ label = "both", set = {} }]
"""


def cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True,
                          text=True, timeout=timeout, **kw)


def popen(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "orchestrator", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def one_line(err: str, *words):
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], err
    return lines[0]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def on_disk(out: Path) -> dict:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*/summary.json")}


def wait_for(cond, proc, limit=240.0, what=""):
    """Poll ``cond`` until true; the process must still run (bounded by ``limit`` s: a
    guard against a hang, not a timing assertion)."""
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, (what, proc.communicate())
        assert time.monotonic() - t0 < limit, f"waited {limit} s for {what}"
        time.sleep(0.02)


@contextlib.contextmanager
def mounted_tmpfs(path: Path, options: str):
    """A tmpfs mounted at ``path`` (root only); skips the test where mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@contextlib.contextmanager
def read_only_folder(path: Path):
    """A folder this process cannot write in: chmod 555, or for root (whom permissions do not
    stop) a read-only tmpfs."""
    if os.geteuid() != 0:
        path.mkdir()
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)
    else:
        with mounted_tmpfs(path, "ro,size=64k") as p:
            yield p


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of one worker process on 127.0.0.1 for ``--scheduler``."""
    from distributed import LocalCluster
    c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                     dashboard_address="127.0.0.1:0")
    yield c
    c.close()


# ------------------------------------------------------------------------------ refusals
BAD_OVERRIDES = [
    ('metrics = ["nosuch"]', ["study.speed.metrics", "'nosuch'", "airgap_max_mm"]),
    ('metrics = "airgap_max_mm"', ["study.speed.metrics", "list"]),
    ('metrics = []', ["study.speed.metrics", "non-empty"]),
    ('series = [{ label = "a", colour = "red" }]', ["'colour'", "label, set, x_values"]),
    ('series = [{ label = "a" }, { label = "a" }]', ["'a'", "twice"]),
    ('title = ""', ["study.speed.title"]),
    ('title = 3', ["study.speed.title"]),
]


@pytest.mark.parametrize("body,words", BAD_OVERRIDES)
def test_study_override_that_cannot_be_used_is_refused(tmp_path, capsys, body, words):
    """A ``[study.NAME]`` value the study would ignore or cannot use: exit 2, one line naming
    the key and what is allowed, nothing at ``--out``."""
    from orchestrator.cli import main
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"[study.speed]\n{body}\n")
    out = tmp_path / "o"
    assert main(["study", "speed", str(cfg), "--out", str(out)]) == 2
    one_line(capsys.readouterr().err, *words)
    assert not out.exists()


def refusals(tmp_path, fmus_dir):
    f = str(fmus_dir)
    o = str(tmp_path / "o")
    return [
        (["study", "speed", "--out", "", "--fmus", f], "--out is empty"),
        (["study", "speed", "--out", o, "--scheduler", "", "--fmus", f], "--scheduler is empty"),
        (["study", "speed", "--out", o, "--fmus", ""], "--fmus is empty"),
        (["study", "speed", "--out", o, "--fmus", "/etc/passwd"], "--fmus '/etc/passwd'"),
        (["study", "speed", "--out", "/etc/passwd", "--fmus", f], "--out '/etc/passwd'"),
        (["study", "speed", "--out", "/etc/passwd/x", "--fmus", f], "--out '/etc/passwd/x'"),
        (["study", "speed", "--out", o, "--fmus", f, "--workers", "0"], "--workers = 0"),
        (["study", "speed", "--out", o, "--fmus", f, "--workers", "2", "--scheduler",
          "tcp://127.0.0.1:1"], "--workers = 2"),
        (["study", "speed", "--out", o, "--fmus", f, "--scheduler", "tcp://127.0.0.1:8786",
          "--worker-timeout", "0"], "--worker-timeout = 0"),
        (["study", "speed", "--out", o, "--fmus", f, "--scheduler", "http://127.0.0.1:1"],
         "--scheduler http://127.0.0.1:1"),
        (["criterion", "--max-gap-mm", "4", "--speed-kmh", "110", "--out", "", "--fmus", f],
         "--out is empty"),
        (["criterion", "--max-gap-mm", "4", "--speed-kmh", "110", "--out", "/etc/passwd",
          "--fmus", f], "--out '/etc/passwd'"),
        (["criterion", "--max-gap-mm", "4", "--speed-kmh", "110", "--out", o,
          "--fmus", "/etc/passwd"], "--fmus '/etc/passwd'"),
        (["criterion", "--max-gap-mm", "4", "--speed-kmh", "110", "--out", o, "--fmus", f,
          "--workers", "0"], "--workers = 0"),
        (["compare-controllers", "--speeds", "", "--out", o, "--fmus", f], "--speeds is empty"),
        (["compare-controllers", "--speeds", "200,,300", "--out", o, "--fmus", f],
         "--speeds '200,,300': item 2 is empty"),
        (["compare-controllers", "--deflection-ratios", "", "--out", o, "--fmus", f],
         "--deflection-ratios is empty"),
        (["compare-controllers", "--deflection-ratios", "1000,", "--out", o, "--fmus", f],
         "item 2 is empty"),
        (["compare-controllers", "--out", "", "--fmus", f], "--out is empty"),
        (["compare-controllers", "--out", o, "--fmus", ""], "--fmus is empty"),
        (["compare-controllers", "--out", o, "--fmus", "/etc/passwd"], "--fmus '/etc/passwd'"),
        (["stability", "--out", o, "--fmus", ""], "--fmus is empty"),
        # an empty CONFIG argument is not the folder "." (Path("") is ".")
        (["study", "speed", "", "--out", o, "--fmus", f], "(CONFIG) is empty"),
        (["criterion", "", "--max-gap-mm", "4", "--speed-kmh", "110", "--out", o, "--fmus", f],
         "(CONFIG) is empty"),
        (["compare-controllers", "", "--out", o, "--fmus", f], "(CONFIG) is empty"),
    ]


def test_empty_and_unusable_options_are_refused_before_anything(fmus, tmp_path, capsys):
    """Empty options are refused, not replaced by the defaults or dropped; a path that cannot
    be used names its own option (``--fmus /etc/passwd`` names --fmus); ``--workers 0`` and the
    other cluster refusals create nothing (no ``--out/cases``)."""
    from orchestrator.cli import main
    cwd = os.getcwd()
    os.chdir(tmp_path)               # a default that slipped through would land here
    try:
        for args, words in refusals(tmp_path, fmus["vehicle"].parent):
            assert main(args) == 2, args
            one_line(capsys.readouterr().err, words)
            assert not (tmp_path / "o").exists(), args
            assert not (tmp_path / "results").exists(), args
    finally:
        os.chdir(cwd)


def test_read_only_out_is_refused_before_computing(fmus, tmp_path):
    """``--out`` in (or being) a read-only folder: exit 2, one line naming --out, before any
    cluster starts."""
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    with read_only_folder(tmp_path / "ro") as ro:
        for out in (ro, ro / "x"):
            for args in (["study", "speed", str(cfg)],
                         ["criterion", str(cfg), "--max-gap-mm", "4", "--speed-kmh", "110"]):
                p = cli(*args, "--out", str(out), "--fmus", str(fmus["vehicle"].parent))
                assert p.returncode == 2, p.stdout + p.stderr
                one_line(p.stderr, f"--out '{out}'")
                assert "dask:" not in p.stdout
        assert list(ro.iterdir()) == []


# ----------------------------------------------------------------------------- schedulers
def test_scheduler_that_is_not_dask_fails_in_bounded_time(fmus, tmp_path):
    """``--scheduler`` at a ``python -m http.server``: it accepts the connection but never
    speaks Dask's protocol. The study fails with one line (exit 2) instead of waiting for ever
    (the subprocess timeout bounds the test), and creates nothing."""
    port = free_port()
    http = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind",
                             "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=tmp_path)
    try:
        t0 = time.monotonic()
        while True:                     # until the server listens
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
                break
            assert http.poll() is None and time.monotonic() - t0 < 60
            time.sleep(0.05)
        cfg = tmp_path / "short.toml"
        cfg.write_text(SHORT)
        out = tmp_path / "o"
        p = cli("study", "speed", str(cfg), "--out", str(out), "--fmus",
                str(fmus["vehicle"].parent), "--scheduler", f"tcp://127.0.0.1:{port}", timeout=120)
        assert p.returncode == 2, p.stdout + p.stderr
        one_line(p.stderr, f"--scheduler tcp://127.0.0.1:{port}", "not a Dask scheduler")
        assert not out.exists()
    finally:
        http.terminate()
        http.wait(30)
    # the same port with nothing behind it (a scheduler that died): refused, nothing created
    p = cli("study", "speed", str(cfg), "--out", str(out), "--fmus", str(fmus["vehicle"].parent),
            "--scheduler", f"tcp://127.0.0.1:{port}", timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    # one wording, whether distributed's connect or the probe's own wait gives up first
    one_line(p.stderr, f"--scheduler tcp://127.0.0.1:{port}", "nothing answers at that address")
    assert not out.exists()


def test_scheduler_without_workers_says_so_and_gives_up(fmus, tmp_path):
    """A scheduler with no workers: a note that says how long it waits, then after
    ``--worker-timeout`` one error line naming --scheduler, exit 2, nothing created."""
    from distributed import LocalCluster
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    out = tmp_path / "o"
    with LocalCluster(n_workers=0, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as empty:
        p = cli("study", "speed", str(cfg), "--out", str(out), "--fmus",
                str(fmus["vehicle"].parent), "--scheduler", empty.scheduler_address,
                "--worker-timeout", "2", timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    note, err = p.stderr.strip().splitlines()
    assert note.startswith("note: ") and "no workers" in note and "up to 2 s" in note
    assert err.startswith("error: --scheduler ") and "no worker joined within 2 s" in err
    assert not out.exists()


def test_scheduler_whose_workers_all_leave_mid_study_stops_with_a_line(fmus, tmp_path):
    """The only worker of the ``--scheduler`` cluster leaves once a case is on disk: a note
    says so, and after ``--worker-timeout`` the study stops with one error line (exit 1:
    stopped midway), the finished cases kept, instead of waiting for ever."""
    from distributed import LocalCluster
    cfg = tmp_path / "c.toml"
    cfg.write_text(TITLED)
    out = tmp_path / "o"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as c:
        proc = popen("study", "speed", str(cfg), "--out", str(out), "--fmus",
                     str(fmus["vehicle"].parent), "--scheduler", c.scheduler_address,
                     "--worker-timeout", "2", "--no-progress")
        wait_for(lambda: len(on_disk(out) if (out / "cases").is_dir() else {}) >= 1, proc,
                 what="a case on disk")
        c.scale(0)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stderr
    *notes, err = stderr.strip().splitlines()
    assert notes and all(n.startswith("note: ") and "no workers left" in n for n in notes), stderr
    assert err.startswith("error: --scheduler ") and "no worker for 2 s" in err, stderr
    n = len(on_disk(out))
    assert 1 <= n < 3 and f"{n} of 3 cases are on disk" in err


# ------------------------------------------------------------------------------ interrupts
def _workers_started(pid: int) -> bool:
    import psutil
    with contextlib.suppress(psutil.Error):
        return any("spawn_main" in " ".join(c.cmdline())
                   for c in psutil.Process(pid).children(recursive=True))
    return False


@pytest.mark.parametrize("command", ["study", "criterion"])
def test_sigint_while_the_local_cluster_starts_interrupts(fmus, tmp_path, command):
    """SIGINT once the LocalCluster is spawning its worker: not lost (the command used to run
    to the end with exit 0). Exit 130, one line, no traceback, no case on disk (none had
    finished), no ``--out/cases``."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(TITLED)
    out = tmp_path / "o"
    args = (["study", "speed", str(cfg)] if command == "study" else
            ["criterion", str(cfg), "--max-gap-mm", "4", "--speed-kmh", "110"])
    proc = popen(*args, "--out", str(out), "--fmus", str(fmus["vehicle"].parent),
                 "--workers", "1", "--no-progress")
    wait_for(lambda: _workers_started(proc.pid), proc, what="a worker process")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    line = one_line(stderr, "interrupted by SIGINT")
    assert "0 " in line
    assert not (out / "cases").exists()


def test_interrupts_mid_study_keep_the_finished_cases_then_it_completes(fmus, tmp_path):
    """Ctrl-C as a terminal sends it (SIGINT to the whole process group, the workers too)
    once a case is on disk, then SIGTERM to the command of the rerun once one more is: each
    time exit 130 with one line and no traceback (no KeyboardInterrupt from a worker, no
    CommClosedError), every finished case kept and untouched. The third run computes only the
    rest and finishes; the overridden title and metrics reach the figure (its PNG title and
    description) and report.md, and the extra metric aggregate.csv."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(TITLED)
    out = tmp_path / "o"
    args = ["study", "speed", str(cfg), "--out", str(out), "--fmus", str(fmus["vehicle"].parent),
            "--workers", "1", "--no-progress"]
    kept: dict = {}
    for sig, group in ((signal.SIGINT, True), (signal.SIGTERM, False)):
        proc = popen(*args, start_new_session=group)
        n0 = len(kept)
        wait_for(lambda: len(on_disk(out) if (out / "cases").is_dir() else {}) > n0, proc,
                 what="one more case on disk")
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 130, stdout + stderr
        one_line(stderr, f"interrupted by {signal.Signals(sig).name}: ", "of 3 cases are on disk")
        now = on_disk(out)
        assert all(now[k] == t for k, t in kept.items())
        kept = now
        for k in kept:
            assert json.loads((out / "cases" / k / "summary.json").read_text())["status"] == "ok"
    assert 2 <= len(kept) < 3, "the study finished before the interrupts: nothing to resume"

    p = cli(*args)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"3 cases: {len(kept)} on disk, {3 - len(kept)} to compute" in p.stdout
    assert "Traceback" not in p.stderr
    assert all(on_disk(out)[k] == t for k, t in kept.items())
    report = (out / "report.md").read_text()
    assert "### speed: Tiny study: three speeds" in report
    assert "Plotted: `airgap_max_mm`, `current_peak_A`." in report
    with open(out / "aggregate.csv") as f:
        agg = [r for r in csv.DictReader(f) if r["metric"] == "current_peak_A"]
    assert len(agg) == 3 and all(float(r["mean"]) > 0 for r in agg)
    from PIL import Image
    with Image.open(out / "fig6.png") as im:
        assert im.info["Title"] == "Tiny study: three speeds"
        assert im.info["Description"] == "metrics: airgap_max_mm, current_peak_A"


# ------------------------------------------------------------------------------ full disk
def test_full_disk_mid_study_is_one_line_and_no_temporary_file(fmus, cluster, tmp_path):
    """A study into a 32 KiB tmpfs: the disk fills after a few cases. Exit 1 with one line
    ("No space left on device", how many cases are on disk), no traceback, no temporary or
    0-byte file left, every case on disk complete JSON. (Root only: a tmpfs is mounted.)"""
    cfg = tmp_path / "c.toml"
    cfg.write_text(SHORT + """
[study.speed]
x_values = [110, 100, 90, 80, 70, 60, 50, 40]
series = [{ label = "both", set = {} }, { label = "rigid", set = { "guideway.rigid" = true } }]
""")
    with mounted_tmpfs(tmp_path / "tiny", "size=32k") as tiny:
        out = tiny / "o"
        p = cli("study", "speed", str(cfg), "--out", str(out), "--fmus",
                str(fmus["vehicle"].parent), "--scheduler", cluster.scheduler_address,
                "--no-progress")
        assert p.returncode == 1, p.stdout + p.stderr
        line = one_line(p.stderr, "No space left on device", "cases are on disk in")
        assert line.startswith("error: cannot ")
        files = [q for q in tiny.rglob("*") if q.is_file()]
        assert not [q for q in files if q.name.startswith(".") or q.stat().st_size == 0], files
        for q in files:
            if q.name == "summary.json":
                got = json.loads(q.read_text())
                assert got["status"] == "ok", got.get("message")


# ------------------------------------------------------------------------------ criterion
def test_criterion_json_entry_of_a_failed_probe_is_null_with_why():
    """A failed probe's gap is infinite for the solver; in criterion.json it is null with a
    note (strict JSON: no ``Infinity``)."""
    from orchestrator.studies.criterion import FAILED_GAP_NOTE, probe_entry
    e = probe_entry(600.0, math.inf, [math.inf, 3.5])
    text = json.dumps(e, allow_nan=False)
    assert json.loads(text) == {"deflection_ratio": 600.0, "airgap_max_mm": None,
                                "airgap_max_mm_per_seed": [None, 3.5], "note": FAILED_GAP_NOTE}
    assert "note" not in probe_entry(2400.0, 3.25, [3.25])


@pytest.mark.slow          # about 8 probes in sequence on one warm worker
def test_criterion_with_failing_probes_writes_strict_json(fmus, cluster, tmp_path):
    """At 300 km/h the short case's soft girders (DR 1200) open a magnet's gap beyond its
    range: the probe fails, counts as beyond the limit, and criterion.json (written
    atomically: no temporary file beside it) parses as strict JSON with null and a note."""
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    out = tmp_path / "crit"
    p = cli("criterion", str(cfg), "--max-gap-mm", "9.5", "--speed-kmh", "300", "--dr-min", "1200",
            "--dr-max", "2400", "--scheduler", cluster.scheduler_address, "--fmus",
            str(fmus["vehicle"].parent), "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr

    def no_constant(c):
        raise AssertionError(f"not JSON: {c}")
    r = json.loads((out / "criterion.json").read_text(), parse_constant=no_constant)
    failed = [q for q in r["probes"] if q["airgap_max_mm"] is None]
    assert failed and all("null" in q["note"] for q in failed) and r["failed_probes"]
    assert r["deflection_ratio"] > 1200 and [q.name for q in out.iterdir() if q.name.startswith(".")] == []
