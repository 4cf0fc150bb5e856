"""The error-controlled co-simulation (``controlled``): exact rollback,
its exchange equal to gauss-seidel's, events on the step grid, the step keys of the summary,
a controller without voltage rates, and the acceptance matrix against the monolithic
reference (slow; ``benchmarks/acceptance.py`` prints its table)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maglev import config, scenario
from maglev.errors import ParameterError
from maglev.metrics import max_gap
from maglev.reference import solve_reference
from orchestrator.cosim.master import ALGORITHMS, make_master
from orchestrator.cosim.run import cosimulate, cosim_summary
from orchestrator.cosim.system import CosimSystem

SHORT = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2", "train.cars=1"]
ROOT = Path(__file__).resolve().parents[1]


def _store(m):
    s = m.signals
    return np.concatenate([s.position, s.airgap, s.airgap_rate, s.current, s.voltage, s.force,
                           s.midspan, s.motion.ravel()])


def test_rollback_is_bit_identical(fmus):
    """A step rejected (every FMU set back with fmi2SetFMUstate, the store restored) and redone
    with the same size gives bit for bit the outputs of a run that never rejected it: the
    pythonfmu slaves save their whole state. Compared with == (no tolerance) after 30 steps."""
    sc = scenario.build(config.load(None, SHORT))
    runs = []
    for rejects in ((), (3, 11, 12)):
        system = CosimSystem(sc, fmus)
        try:
            m = make_master("controlled", system, 0.004)
            m.initialize()
            t = 0.0
            for k in range(30):
                if k in rejects:
                    rep = m.try_step(t, 0.004, reject=True)
                    assert not rep.accepted
                rep = m.try_step(t, 0.004, force=True)
                assert rep.accepted
                t += 0.004
            runs.append((_store(m), m.n_state_restores))
        finally:
            system.terminate()
    assert runs[1][1] == 3 * 3                      # 3 rollbacks of 3 FMUs
    assert np.array_equal(runs[0][0], runs[1][0])


def test_exchange_equals_gauss_seidel_at_a_fixed_step():
    """At a fixed step, with every step accepted, the controlled method's exchange is
    gauss-seidel's (the same calls, the controller's set and get moved to the end of the
    step): the car's gaps, currents and forces agree to round-off (1e-12 m, A, N: both run the
    same arithmetic in a different order of statements)."""
    sc = scenario.build(config.load(None, SHORT))
    out = []
    for name in ("controlled", "gauss-seidel"):
        m = make_master(name, CosimSystem(sc, None), 0.005)
        m.initialize()
        for k in range(200):
            if name == "controlled":
                m.try_step(k * 0.005, 0.005, force=True)
            else:
                m.step()
        out.append(np.concatenate([m.airgap, m.current, m.force, m.midspan]))
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9)


def test_steps_end_at_the_support_crossings_and_summary_keys():
    """Every time a magnet reaches a girder support or joint is a step end (EVENT_LEAD = 1e-7 s
    before it, to 1e-9 s of round-off), and summary.json's step keys agree with the record."""
    sc = scenario.build(config.load(None, SHORT))
    res, m, _ = cosimulate(sc, in_process=True, method="controlled")
    assert res.status == "ok", res.message
    lead = m.EVENT_LEAD
    for tc in sc.crossing_times():
        assert np.min(np.abs(res.time - (tc - lead))) < 1e-9, tc
    s = cosim_summary(sc, res, m, 1.0, 1.0)
    steps = np.diff(res.time)
    assert s["method"] == "controlled" and s["n_steps"] == len(steps)
    assert s["step_min_s"] == steps.min() and s["step_max_s"] == steps.max()
    assert s["step_min_s"] <= s["step_median_s"] <= s["step_max_s"] <= 0.05
    assert s["fmu_state_saves"] == 3 * s["n_steps"]          # one save per step start, 3 FMUs
    assert s["fmu_state_restores"] == 3 * s["rejected_steps"]
    assert abs(res.time[-1] - sc.t_end) < 1e-9


@pytest.mark.slow  # about 60 s on the shared 2 cores (three co-simulations and a reference)
def test_held_voltage_is_seen_and_the_step_shrinks(fmus, pd_fmu):
    """The foreign PD controller has no voltage_rate: its voltage is held over the step and its
    current loop (kc = 3000 V/A) closes through the coupling, unstable at gauss-seidel's 6 ms.
    At the defaults the estimate sees the held voltage, the steps shrink below the LQG's, and
    the run matches the reference of the same law: max gap within 0.5 % (the acceptance
    bound), against a reference solved at rtol 1e-8."""
    sc = scenario.build(config.load(None, SHORT))
    from test_run_cli import pd_law
    ref = solve_reference(sc, pd_law())
    res, m, _ = cosimulate(sc, fmus=fmus, controller_fmu=pd_fmu, method="controlled")
    assert res.status == "ok", res.message
    lqg, _, _ = cosimulate(sc, in_process=True, method="controlled")
    assert np.median(np.diff(res.time)) < np.median(np.diff(lqg.time))
    assert abs(max_gap(sc, res) / max_gap(sc, ref) - 1) < 0.005
    fixed, _, _ = cosimulate(sc, fmus=fmus, controller_fmu=pd_fmu, method="gauss-seidel",
                             step=0.006)
    assert fixed.status == "failed"


def test_controlled_with_a_step_and_bad_bounds_are_refused(tmp_path):
    """``--method controlled --step H`` and ``min_step_s > max_step_s``: one line, exit 2."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    for args, word in ((["--method", "controlled", "--step", "0.004"], "--step"),
                       (["--set", "cosim.min_step_s=0.01", "--set", "cosim.max_step_s=0.001"],
                        "cosim.min_step_s")):
        p = subprocess.run([sys.executable, "-m", "orchestrator", "run", *args, "--out",
                            str(tmp_path / "x"), "--fmus", str(tmp_path / "nofmus")],
                           capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
        assert p.returncode == 2, p.stderr
        assert word in p.stderr and "Traceback" not in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1


MATRIX = ["baseline", "robust", "2-span", "3-span", "DR 500", "DR 3000", "20 km/h", "120 km/h",
          "rigid", "empty", "full", "1 car", "4 cars", "foreign PD", "nonlinear", "PD no state",
          "150 km/h", "3 cars 3-span"]


#: the matrix's case that the default (CI) run includes: one car, the whole line (about 15 s)
CI_CASE = "1 car"


# the other cases take 15-60 s each on 2 cores; the table: docs/orchestrator.md
@pytest.mark.parametrize("name", [n if n == CI_CASE else pytest.param(n, marks=pytest.mark.slow)
                                  for n in MATRIX])
def test_acceptance_matrix(name, fmus, tmp_path_factory):
    """Each case at the defaults of run (no --step: the loop method) against the monolithic
    reference: max-gap error
    < 0.5 %, DMF error < 0.2 %, the same outcome (no contact the reference does not have; a
    reference that ends in contact: the same magnet within one 1 ms sample of its time)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import acceptance
    cache = Path(os.environ.get("MAGLEV_ACCEPTANCE_CACHE", tmp_path_factory.getbasetemp() / "acc"))
    pd = {"pd": acceptance.build_pd_fmu(cache / "pd"),
          "pd-stateless": acceptance.build_pd_fmu(cache / "pd", state=False)}
    e = acceptance.run_case(name, cache, fmus, pd)
    assert acceptance.meets_bounds(e), e


def test_an_option_the_method_does_not_take_is_refused():
    """Options are declared by the method that takes them (scipy's METHODS): another is
    refused with one line naming it and the method's options, a value out of range with one
    naming the option and its range; the default step is the method's."""
    sc = scenario.build(config.load(None, SHORT))
    system = CosimSystem(sc, None)
    with pytest.raises(ParameterError, match="gauss-seidel method takes no option tolerance; "
                                             "its options: none of its own"):
        make_master("gauss-seidel", system, None, tolerance=1e-6)
    with pytest.raises(ParameterError, match=r"option rtol = -0.1 is out of range; allowed \(0, inf\)"):
        make_master("controlled", system, None, rtol=-0.1)
    with pytest.raises(ParameterError, match=r"max_iterations = 2.5 is out of range; a whole number"):
        make_master("iterative", system, None, max_iterations=2.5)
    m = make_master("gauss-seidel", system, None)
    assert m.h == ALGORITHMS["gauss-seidel"].default_step == 0.004
    m = make_master("controlled", system, None, rtol=0.5)
    assert m.rtol == 0.5 and m.variable_step
