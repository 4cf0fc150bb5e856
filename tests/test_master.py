"""Master algorithms against the monolithic reference: observed orders, accuracy at the
default step, the iterative method's tolerance, the multirate controller.

The algorithms step the plain-Python components in process here (the FMUs are thin wrappers
of the same components: ``test_fmu_run_equals_in_process_run`` shows the two agree to
round-off), so that the convergence studies fit in CI's time.
"""

import numpy as np
import pytest

from maglev import config, scenario
from orchestrator.analysis.convergence import errors, observed_orders, study
from orchestrator.cosim.master import DEFAULT_FIXED_METHOD, DEFAULT_STEP
from orchestrator.cosim.run import cosimulate

TWO_SPAN = ("guideway.girders=2", "guideway.spans_per_girder=2")


# CI runs the default method; the others are slow cases (-m slow), minutes each on 2 cores
@pytest.mark.parametrize("method", ["gauss-seidel",
                                    pytest.param("iterative", marks=pytest.mark.slow)])
def test_second_order_on_the_baseline(method, reference_cache):
    """Errors of the gap histories and midspan deflections at h, h/2, h/4 (8, 4, 2 ms) fall
    at order 2: every coupled input is a straight line over the step (the surface as the
    secant to the guideway's surface at t_k+1, the voltage, force and gap along their rates,
    or the secants of the iteration). The observed orders lie in [1.6, 2.5] (measured
    1.95-2.03); a first-order coupling gives 1.0-1.2 here."""
    sc, ref = reference_cache()
    rows = study(sc, ref, method, [0.008, 0.004, 0.002])
    assert all("failed" not in r for r in rows), rows
    for key in ("gap", "midspan"):
        p = observed_orders(rows, key)
        assert all(1.6 < o < 2.5 for o in p), (key, p, rows)
    assert rows[-1]["gap"] < 0.01 and rows[-1]["midspan"] < 0.001


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_jacobi_converges_at_first_order_at_least(reference_cache):
    """Jacobi reads every output right after the step, computed with the inputs extrapolated
    along their rates at t_k: second order while the surface is smooth, but in a step that
    crosses a change of slope (a girder end) the gaps it reads are O(h) wrong, so the
    max-norm error on six girders tends to order 1 (measured 1.95 then 1.53 at 4-2-1 ms;
    2.14, 2.01 on the two-girder line). Bounds: [0.8, 2.5] and a 1 ms gap error below 2 %
    of the peak (measured 1.0 %)."""
    sc, ref = reference_cache()
    rows = study(sc, ref, "jacobi", [0.004, 0.002, 0.001])
    p = observed_orders(rows, "gap")
    assert all(0.8 < o < 2.5 for o in p), (p, rows)
    assert all(1.6 < o < 2.5 for o in observed_orders(rows, "midspan")), rows
    assert rows[-1]["gap"] < 0.02


@pytest.mark.parametrize("method,steps", [
    pytest.param("jacobi", [0.004, 0.002], marks=pytest.mark.slow),
    ("gauss-seidel", [0.008, 0.004]),
    pytest.param("iterative", [0.008, 0.004], marks=pytest.mark.slow)])
def test_second_order_on_a_two_span_girder(method, steps, reference_cache):
    """The same on two continuous two-span girders (FE modes): one halving (measured 2.0-2.2)."""
    sc, ref = reference_cache(*TWO_SPAN)
    rows = study(sc, ref, method, steps)
    for key in ("gap", "midspan"):
        p = observed_orders(rows, key)[0]
        assert 1.6 < p < 2.5, (key, p, rows)


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_multirate_controller_is_first_order(reference_cache):
    """A digital controller holds its voltage over its sample period (here 2 steps): the
    zero-order hold makes the method first order (observed order in [0.7, 1.4])."""
    sc, ref = reference_cache()
    rows = []
    for h in (0.002, 0.001):
        sc.config["cosim"]["controller_period_s"] = 2 * h     # the fixture's copy: ours
        rows += study(sc, ref, "multirate", [h])
    p = observed_orders(rows, "gap")[0]
    assert 0.7 < p < 1.4, rows


def test_default_step_is_the_largest_meeting_the_bounds(reference_cache):
    """With the default method at its default step, and at every step of the 1 ms grid below
    it, the max-gap error is below 1 % and the DMF error below 0.5 %; one millisecond more
    breaks a bound. The max gap is one extreme value, 2 m past a girder joint, so its error
    is not monotonic in the step (it depends on where the joint falls in a step): some
    larger steps meet the bounds again by chance (measured at 8-12 ms), which is why the
    default is the largest step below which every step meets them."""
    sc, ref = reference_cache()
    h = DEFAULT_STEP[DEFAULT_FIXED_METHOD]
    steps = [round(h - 0.001 * i, 6) for i in range(3, -1, -1)] + [round(h + 0.001, 6)]
    rows = study(sc, ref, DEFAULT_FIXED_METHOD, steps)
    for r in rows[:-1]:
        assert r["max_gap"] < 0.01 and r["dmf"] < 0.005, r
    above = rows[-1]
    assert above.get("failed") or above["max_gap"] >= 0.01 or above["dmf"] >= 0.005, above


@pytest.mark.parametrize("method", ["jacobi", pytest.param("iterative", marks=pytest.mark.slow),
                                    pytest.param("multirate", marks=pytest.mark.slow)])
def test_every_method_meets_the_bounds_at_its_default_step(method, reference_cache):
    """The other methods at their default steps (docs/orchestrator.md): max-gap error below
    1 % and DMF error below 0.5 % (measured: jacobi 1 ms 0.50 % / 0.02 %, iterative 5 ms
    0.75 % / 0.01 % (at the calibrated defaults), multirate 0.5 ms 0.59 % / 0.05 %); the multirate one, below the
    reference's 1 ms samples, is compared at those samples."""
    sc, ref = reference_cache()
    r = study(sc, ref, method, [DEFAULT_STEP[method]])[0]
    assert r["max_gap"] < 0.01 and r["dmf"] < 0.005, r


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_iterative_meets_its_tolerance_and_beats_gauss_seidel(reference_cache):
    sc, ref = reference_cache()
    h = 0.004
    res, m, _ = cosimulate(sc, method="iterative", step=h, in_process=True)
    assert m.n_cap_hits == 0
    assert m.max_final_change < sc.config["cosim"]["tolerance"]
    assert m.n_iterations >= 2 * m.n_steps          # it really iterates
    gs, _, _ = cosimulate(sc, method="gauss-seidel", step=h, in_process=True)
    assert errors(sc, res, ref)["gap"] <= errors(sc, gs, ref)["gap"]
    assert errors(sc, res, ref)["midspan"] <= errors(sc, gs, ref)["midspan"]


def test_iteration_cap_is_reported(reference_cache):
    sc, _ = reference_cache()
    sc.config["cosim"]["max_iterations"] = 1             # the fixture's copy: ours
    res, m, _ = cosimulate(sc, method="iterative", step=0.008, in_process=True)
    assert m.n_cap_hits == m.n_steps and res.info["iteration_cap_hits"] == m.n_steps


def test_fmu_run_equals_in_process_run(fmus):
    """The FMUs and the in-process components give the same result (one girder, 1 s): the FMU
    layer only moves values."""
    sc = scenario.build(config.load(None, ["guideway.girders=1", "guideway.lead_in_m=10"]))
    a, _, _ = cosimulate(sc, fmus=fmus, method="gauss-seidel", step=0.005)
    b, _, _ = cosimulate(sc, method="gauss-seidel", step=0.005, in_process=True)
    np.testing.assert_allclose(a.gap, b.gap, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.midspan, b.midspan, rtol=0, atol=1e-12)


def test_unknown_method_lists_the_valid_ones(reference_cache):
    from maglev.errors import ConfigError
    sc, _ = reference_cache()
    with pytest.raises(ConfigError, match="jacobi, gauss-seidel, iterative, multirate, controlled"):
        cosimulate(sc, method="rk4", in_process=True)
