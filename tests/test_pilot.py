"""The levitation loop's step bound (``orchestrator/cosim/pilot.py``): the Richardson estimate on
histories of known error, and the real pilot of the FMUs against the monolithic reference."""

import math

import numpy as np
import pytest

from maglev import config, scenario
from maglev.reference import solve_reference
from maglev.scenario import FADE_FRACTION
from orchestrator.cosim import pilot
from orchestrator.cosim.run import cosimulate

SHORT = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2", "train.cars=1"]


@pytest.mark.parametrize("p", [1.0, 2.0])
def test_estimate_recovers_order_and_step_of_a_known_error(p):
    """Gap histories A (1 + C h^p) sin(w t): the estimate's order is p and its step the h with
    C h^p = rtol, to 1 % (the estimate divides by the finest amplitude, A (1 + C (h0/4)^p),
    at most 0.13 % from A here)."""
    h0, C, rtol = 0.008, 0.005 / 0.008 ** p, 0.004
    t_end, w = 3.0, 2 * math.pi * 2.8
    g = []
    for k in range(3):
        h = h0 / 2 ** k
        t = np.arange(int(round(t_end / h)) + 1) * h
        g.append((1 + C * h ** p) * np.sin(w * t)[:, None] * np.ones(3))
    h, order, err = pilot._estimate(g, h0, 0.5, rtol)
    assert order == pytest.approx(p, abs=1e-6)
    assert h == pytest.approx((rtol / C) ** (1 / p), rel=0.01)
    assert err == pytest.approx(C * (h0 / 4) ** p, rel=0.01)


def _peaks(t, g, t0, t1, w=0.25):
    edges = np.arange(t0, t1 + 1e-12, w)
    return np.array([np.abs(g[(t >= a) & (t < b)]).max() for a, b in zip(edges[:-1], edges[1:])])


@pytest.mark.parametrize("rtol", [
    0.002,
    pytest.param(0.004, marks=pytest.mark.xfail(strict=True, reason=(
        "at the calibration on the mean over seeds 1-4 (softness 0.6) the estimate at the "
        "controlled method's 0.4 % gives 2.56 ms, where the peaks are 1.10 % off (2.7 rtol; "
        "softness 0.55 met 2 rtol); the loop method's default 0.2 % gives 1.77 ms, 0.26 %"))),
])
def test_pilot_bound_meets_its_tolerance_against_the_reference(fmus, tmp_path, rtol):
    """The pilot of the real FMUs (one car, rigid track) gives an order near 2 (the LQG's
    voltage rates make the exchange second order) and a step at which fixed-step gauss-seidel's
    windowed peak gaps are within 2 rtol of the monolithic reference's (a Richardson estimate
    from three steps, not a bound: the factor 2 is its margin); the second call is the cache's.
    At the loop method's default rtol (0.002) it holds; at the controlled method's (0.004) the
    estimate is optimistic at today's calibration (the xfail's reason, measured)."""
    cfg = config.load(None, SHORT)
    lb = pilot.loop_bound(cfg, fmus=fmus, rtol=rtol, cache_dir=tmp_path)
    assert lb.step_s is not None, lb.note
    assert 1.5 < lb.order < 2.5
    assert 1e-4 < lb.step_s <= pilot.H0
    pilot._memo.clear()
    # what run asks before it forks a child for the pilot: the same bound, from the file
    looked = pilot.cached_loop_bound(cfg, fmus=fmus, rtol=rtol, cache_dir=tmp_path)
    assert looked is not None and looked.step_s == lb.step_s and looked.wall_s == 0.0
    assert pilot.cached_loop_bound(cfg, fmus=fmus, rtol=2 * rtol, cache_dir=tmp_path) is None
    pilot._memo.clear()
    again = pilot.loop_bound(cfg, fmus=fmus, rtol=rtol, cache_dir=tmp_path)
    assert again.wall_s == 0.0 and again.step_s == lb.step_s
    sc = scenario.build(pilot.pilot_config(cfg))
    ref = solve_reference(sc)
    res, _, _ = cosimulate(sc, fmus=fmus, method="gauss-seidel", step=lb.step_s)
    assert res.status == "ok", res.message
    t0 = FADE_FRACTION * sc.lead_in_m / sc.V         # the pilot's window starts there too
    t1 = min(res.time[-1], ref.time[-1])
    P = _peaks(res.time, res.gap, t0, t1)
    Pr = _peaks(ref.time, ref.gap, t0, t1)
    assert np.abs(P - Pr).max() / Pr.max() < 2 * rtol


@pytest.mark.parametrize("method", ["controlled", "loop"])
def test_the_run_takes_the_bound_and_reports_it(method):
    """A variable-step method's largest step is the pilot's bound (the loop method's: within
    the roughness's bound too) and summary.json says so, with the method's own loop_rtol;
    loop_rtol = 0 turns the pilot off."""
    from orchestrator.cosim.master import ALGORITHMS
    from orchestrator.cosim.run import cosim_summary

    cls = ALGORITHMS[method]
    sc = scenario.build(config.load(None, SHORT + [f"cosim.method={method}"]))
    res, m, _ = cosimulate(sc, in_process=True)
    lb = res.info["loop_bound"]
    cap = (min(cls.roughness_step_bound(sc), cls.girder_step_bound(sc))
           if hasattr(cls, "roughness_step_bound") else math.inf)
    assert lb.step_s is not None and m.max_step == min(lb.step_s, cap)
    assert np.diff(res.time).max() <= m.max_step * (1 + 1e-12)
    s = cosim_summary(sc, res, m, 1.0, 1.0)
    assert s["loop_step_s"] == lb.step_s and s["loop_rtol"] == cls.pilot_rtol
    off = scenario.build(config.load(None, SHORT + [f"cosim.method={method}",
                                                    "cosim.loop_rtol=0"]))
    res0, m0, _ = cosimulate(off, in_process=True)
    assert "loop_bound" not in res0.info and m0.max_step == min(0.05, cap)


def test_pilot_of_a_run_without_roughness_probes_with_the_default_roughness():
    """Deflection only (``roughness.level = "none"``): rigid track without roughness gives
    the pilot no response to measure, so it probes the loop with the normal roughness; the
    run's other settings (speed, load, controller) stay."""
    cfg = config.load(None, ["roughness.level=none", "train.speed_kmh=40", "train.load=full"])
    c = pilot.pilot_config(cfg)
    assert c["roughness"]["level"] == "normal" and c["guideway"]["rigid"] is True
    assert c["train"]["cars"] == 1 and c["train"]["speed_kmh"] == 40 and c["train"]["load"] == "full"
    assert cfg["roughness"]["level"] == "none"          # the run's configuration is untouched


def test_cases_that_vary_only_the_girders_share_one_pilot(fmus, monkeypatch):
    """The pilot runs on rigid track, so its configuration (and so its cache key) leaves the
    girders out: a study's deflection-ratio, span, continuity and damping cases reuse the
    baseline's bound instead of measuring it again. The lead-in stays (it decides which
    roughness the pilot sees). Measured here: the bound at deflection ratio 500 equals the
    baseline's bit for bit when the girders are kept in the pilot's configuration."""
    base = pilot.pilot_config(config.load(None))
    for sets in (["guideway.deflection_ratio=500"], ["guideway.span_m=40", "guideway.girders=3"],
                 ["guideway.spans_per_girder=3", "guideway.damping_ratio=0.05"],
                 ["guideway.rigid=true"]):
        assert pilot.pilot_config(config.load(None, sets)) == base, sets
    assert pilot.pilot_config(config.load(None, ["guideway.lead_in_m=30"])) != base
    # the girders really do not enter: the pilot with them kept gives the same bound
    cfg = config.load(None, ["guideway.deflection_ratio=500"])
    kw = dict(fmus=fmus, rtol=0.002, method="loop",
              controller_parameters=cfg["controller"]["parameters"])
    shared = pilot.loop_bound(cfg, **kw).step_s
    kept = pilot.pilot_config
    monkeypatch.setattr(pilot, "pilot_config",
                        lambda c: {**kept(c), "guideway": {**c["guideway"], "rigid": True}})
    assert pilot.loop_bound(cfg, **kw).step_s == shared
