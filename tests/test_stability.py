"""Coupling stability (``orchestrator.analysis.stability``): the predicted largest stable step against
real co-simulations of the FMUs just below and just above it, and the spectral radius of the
map against the growth of a perturbation in the real FMUs' co-simulation."""

import numpy as np
import pytest

from maglev import config, scenario
from orchestrator.analysis import stability as st
from orchestrator.cosim.run import cosimulate

#: one car on rigid track (the car-controller loop), one girder: a short run
RIGID = ["guideway.rigid=true", "train.cars=1", "guideway.girders=1", "guideway.lead_in_m=20",
         "guideway.lead_out_m=2"]


def _max_gap_mm(res):
    return 1e3 * float(np.abs(res.gap).max())


def test_predicted_limit_separates_stable_from_unstable_runs(fmus):
    """The robust LQG on rigid track, gauss-seidel: the limit from the exact one-step map of the
    in-process components (bisected to 2 %) is where a run of the real FMUs turns unstable:
    at 0.9 of it the run finishes with a max gap of a few mm (the roughness; measured
    3.5 mm), at 1.1 of it a perturbation grows by the radius there (1.1 per step, measured)
    and the magnet leaves the rail range within the run. The map is also checked against the
    real master: the growth per step of a perturbation of the FMUs' co-simulation (FMI only,
    get/set FMU state) equals the matrix's spectral radius at 1.1 of the limit to 2e-3 (the
    power iteration over 300 steps converges to the dominant mode to about 1e-3, measured
    3e-4)."""
    cfg = config.load(None, ["controller.preset=robust"])
    loop = st.Loop(cfg, "car-controller")
    try:
        limit, pts = st.largest_stable(lambda h: loop.radius("gauss-seidel", h),
                                       (0.008, 0.016), rel=0.02)
        rho_above = loop.radius("gauss-seidel", 1.1 * limit)
    finally:
        loop.close()
    # the limit in docs/stability.md (11.44 ms at 1 % bisection)
    assert 0.0110 < limit < 0.0118, limit
    fmi = st.Loop(cfg, "car-controller", fmus=fmus, mode="fmi")
    try:
        growth = fmi.radius("gauss-seidel", 1.1 * limit)
    finally:
        fmi.close()
    assert rho_above > 1.01
    assert abs(growth - rho_above) < 2e-3, (growth, rho_above)
    sc = scenario.build(config.load(None, RIGID + ["controller.preset=robust"]))
    below, _, _ = cosimulate(sc, fmus=fmus, method="gauss-seidel", step=0.9 * limit)
    above, _, _ = cosimulate(sc, fmus=fmus, method="gauss-seidel", step=1.1 * limit)
    assert below.status == "ok", below.message
    # the roughness alone (4.1 mm peak) moves the gap by a few mm (3.5 mm measured); the
    # unstable run goes past 10 mm
    assert _max_gap_mm(below) < 5.0
    assert above.status == "failed" and ("opened beyond" in above.message
                                         or "touched the rail" in above.message), above.message


def test_stability_command_refuses_bad_input(tmp_path, capsys):
    """One line naming the option and the valid choices, exit 2, no traceback (in process:
    the command's own entry point, without an interpreter start)."""
    from orchestrator.cli import main
    code = main(["stability", "--method", "euler", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2
    assert "--method" in err and "gauss-seidel" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_run_warns_before_stepping_beyond_the_limit(fmus, tmp_path, capsys):
    """``run --step`` beyond the limit (robust LQG on rigid track, 13 ms: the car-controller
    loop's radius is 1.09) prints one warning line before stepping, and the run then fails as
    predicted (that a step within the limit gives no warning: the slow cases).
    In process (the command's own entry point), to spare an interpreter start."""
    from orchestrator.cli import main

    sets = sum((["--set", s] for s in RIGID + ["controller.preset=robust"]), [])
    code = main(["run", *sets, "--fmus", str(fmus["vehicle"].parent),
                 "--out", str(tmp_path / "bad"), "--step", "0.013", "--no-progress"])
    err = capsys.readouterr().err.splitlines()
    warnings = [i for i, ln in enumerate(err) if ln.startswith("warning:")]
    assert len(warnings) == 1, err
    w = err[warnings[0]]
    assert "0.013" in w and "gauss-seidel" in w and "unstable" in w
    assert code == 1                    # and it is: the magnet leaves the rail range
    failed = [i for i, ln in enumerate(err) if ln.startswith("error:")]
    assert failed and failed[0] > warnings[0]       # the warning came before the stepping


# -- the limits of the paper's and the robust preset and the foreign PD (docs/stability.md) ------

CASES = {
    "paper": dict(sets=[], foreign=False),
    "robust": dict(sets=["controller.preset=robust"], foreign=False),
    "pd": dict(sets=[], foreign=True),
}


@pytest.mark.slow
@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("case", list(CASES))
def test_limit_of_the_baseline_within_10_percent(case, method, fmus, pd_fmu):
    """The largest stable step of a run (the smaller of the car-controller loop and the moving
    train on the girders) predicted within 10 %: the real baseline run on smooth track at 0.9
    of it finishes, the one at 1.1 of it fails (a magnet leaves the rail range). Smooth track:
    with the roughness, the paper preset's run at 30 ms touches the rail by its error alone
    (the roughness' shortest waves, 1.25 m, pass in 41 ms), stable or not."""
    c = CASES[case]
    cfg = config.load(None, c["sets"])
    ctrl = pd_fmu if c["foreign"] else None
    res = st.analyze(cfg, methods=(method,), loops=("car-controller", "moving"), fmus=fmus,
                     controller_fmu=ctrl)
    limit = res["limit_s"][method]
    assert limit and limit > 0.0
    sc = scenario.build(config.load(None, c["sets"] + ["roughness.level=none"]))
    if c["foreign"]:
        cfg["controller"]["kind"] = str(pd_fmu)
    for f, ok in ((0.9, True), (1.1, False)):
        run, _, _ = cosimulate(sc, fmus=fmus, controller_fmu=ctrl, method=method, step=f * limit)
        assert (run.status == "ok") is ok, (f, limit, run.status, run.message)
        # the warning of run --step agrees
        warning = st.check_step_stability(cfg, method, f * limit, fmus=fmus)
        assert (warning is None) is ok, (f, warning)
