"""Monolithic reference solve: an independent assembly of the coupling, energy balance,
quasi-static limit of the DMF, mode-count convergence of the baseline."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev import config, scenario
from maglev.control.lqg import design_lqg, lqg_as_linear
from maglev.metrics import dmf, energy_residual, max_gap
from maglev.reference import solve_reference
from maglev.vehicle import CarModel


def build(*sets):
    return scenario.build(config.load(None, list(sets)))


@pytest.fixture(scope="module")
def baseline(reference_cache):
    return reference_cache()


def independent_rhs(sc, ctrl):
    """The coupled equations of docs/model.md §2, §4 and §6, assembled magnet by magnet and mode
    by mode with explicit loops: a second, deliberately naive implementation of the coupling."""
    car = CarModel.of(sc.train.car)
    op = car.op
    nc, nq = sc.train.n_cars, sc.line.n_q
    ncs = ctrl.n_states
    V = sc.V

    def rhs(t, Y):
        q, qd = Y[:nq], Y[nq:2 * nq]
        out = np.zeros_like(Y)
        out[:nq] = qd
        qdd = -sc.line.stiffness * q - sc.line.damping * qd
        for k in range(nc):
            X = Y[2 * nq + 13 * k: 2 * nq + 13 * (k + 1)]
            Xc = Y[2 * nq + 13 * nc + ncs * k: 2 * nq + 13 * nc + ncs * (k + 1)]
            r = np.zeros(3)
            rd = np.zeros(3)
            phis = []
            for j in range(3):
                x = sc.x_front0 + sc.offsets[3 * k + j] + V * t
                phi, dphi = sc.line.Phi_dPhi([x])
                zr, zs = sc.roughness.z_slope(np.array([x]))
                r[j] = phi[0] @ q + zr[0]
                rd[j] = phi[0] @ qd + V * (dphi[0] @ q + zs[0])
                phis.append(phi[0])
            y = np.concatenate([X[2:5] - r, X[7:10] - rd, X[10:13]])
            dv = ctrl.Cc @ Xc + ctrl.Dc @ y
            out[2 * nq + 13 * k: 2 * nq + 13 * (k + 1)] = car.derivative(X, dv, r, rd)
            out[2 * nq + 13 * nc + ncs * k: 2 * nq + 13 * nc + ncs * (k + 1)] = ctrl.Ac @ Xc + ctrl.Bc @ y
            for j in range(3):
                F = op.F0[j] + op.k_i[j] * X[10 + j] - op.k_z[j] * (X[2 + j] - r[j])
                qdd = qdd + phis[j] * F
        out[nq:2 * nq] = qdd
        return out
    return rhs, 2 * nq + (13 + ncs) * nc


@pytest.mark.slow  # minutes on 2 cores; CI runs a representative subset (-m slow runs it)
def test_reference_matches_an_independent_assembly():
    """Two cars on one girder with roughness: the reference against the naive assembly above,
    both integrated tightly (the reference with its default fixed-step method, the naive one
    with RK45 at rtol 1e-9). Agreement to 1e-4 of the peak says the vectorised coupling (car
    ordering, mode indexing, feedthrough; the affine stage matrices) is right: a wrong index
    or sign gives errors of order 1. The reference agrees with RK45 at rtol 1e-8 to about
    1e-5 of the peak in the gap histories (docs/model.md)."""
    sc = build("guideway.girders=1", "guideway.lead_in_m=10", "guideway.modes_per_span=3",
               "guideway.lead_out_m=1", "roughness.level='fair'")
    ctrl = lqg_as_linear(design_lqg(sc.train.car, sc.weights))
    ref = solve_reference(sc, ctrl)
    rhs, n = independent_rhs(sc, ctrl)
    t = ref.time[::50]
    brk = np.concatenate([[0], sc.crossing_times(), [t[-1]]])
    Y = np.zeros(n)
    got = []
    nq = sc.line.n_q
    for t0, t1 in zip(brk[:-1], brk[1:]):
        sel = t[(t >= t0) & (t < t1)] if t1 < t[-1] else t[(t >= t0) & (t <= t1)]
        extra = not (sel.size and sel[-1] == t1)
        s = solve_ivp(rhs, (t0, t1), Y, method="RK45", rtol=1e-9, atol=1e-12,
                      t_eval=np.append(sel, t1) if extra else sel)
        got.append(s.y[:, :len(sel)])
        Y = s.y[:, -1]
    Yn = np.hstack(got)
    mid = sc.line.midspan_deflection(Yn[:nq]).T
    zb = np.stack([Yn[2 * nq + 13 * k + 2: 2 * nq + 13 * k + 5] for k in range(2)]).reshape(6, -1).T
    ref_zb = ref.gap[::50] + 0.0          # gap = z_b - r; compare z_b via gap + r
    x = sc.positions(t)
    phi = np.stack([sc.line.Phi(xi) for xi in x])
    r = np.einsum("kmn,nk->km", phi, Yn[:nq]) + sc.roughness.z(x)
    np.testing.assert_allclose(ref.midspan[::50], mid, atol=1e-4 * np.abs(mid).max())
    np.testing.assert_allclose(ref_zb, zb - r, atol=1e-4 * np.abs(zb - r).max())


def test_energy_balance_of_the_baseline(baseline):
    sc, res = baseline
    assert res.status == "ok"
    assert energy_residual(res) < 1e-3
    # the balance is non-trivial: the magnet and cabin inputs are of the order of the result
    EK, ES, EC, EM, ED = res.energy.T
    assert ED[-1] > 0 and np.abs(EM).max() > 0.1 * np.abs(res.energy).max()


def test_baseline_findings(baseline):
    """Paper section 8 finding 8 (DMF < 1.1) and a dynamic response that exists (DMF > 1)."""
    sc, res = baseline
    d = dmf(sc, res)
    assert len(d) == 6
    assert np.all((d > 1.0) & (d < 1.1))
    # a valid linear result: no gap fluctuation reaches the nominal gap
    assert max_gap(sc, res, on_girders=False) < sc.train.car.z0


@pytest.mark.slow         # minutes of reference solves on 2 cores (-m slow)
def test_dmf_tends_to_one_at_crawling_speed():
    """V -> 0: the dynamic midspan deflection tends to the static envelope computed with the
    same modes. At 3.6 km/h the speed parameter is alpha = V/(2 f1 L) = 0.005; the dynamic
    increment of a moving force is of order alpha, so DMF within 1 % of 1 (two modes per span
    keep the integration cheap; the static envelope uses the same two)."""
    sc = build("train.speed_kmh=3.6", "train.cars=1", "guideway.girders=1", "roughness.level='none'",
               "guideway.lead_in_m=10", "guideway.modes_per_span=2", "guideway.lead_out_m=1")
    res = solve_reference(sc)
    assert dmf(sc, res)[0] == pytest.approx(1.0, abs=0.01)


@pytest.mark.slow         # minutes of reference solves on 2 cores (-m slow)
def test_mode_count_convergence(baseline):
    """Doubling the modes per span changes the baseline's max gap and DMF by less than 1 %."""
    sc, res = baseline
    sc2 = build(f"guideway.modes_per_span={2 * sc.girder.modes_per_span}")
    res2 = solve_reference(sc2)
    assert max_gap(sc2, res2) == pytest.approx(max_gap(sc, res), rel=0.01)
    assert dmf(sc2, res2).max() == pytest.approx(dmf(sc, res).max(), rel=0.01)


def test_gap_closing_stops_the_run_and_keeps_the_results():
    """A far too soft girder (DR 150) at 300 km/h makes a magnet leave its operating range:
    the run stops with a message naming car, magnet, time and x, and keeps the samples."""
    sc = build("guideway.deflection_ratio=150", "train.speed_kmh=300", "guideway.girders=2",
               "train.cars=1", "guideway.lead_in_m=20", "roughness.level='none'")
    res = solve_reference(sc)
    assert res.status == "failed"
    assert "car 1 magnet" in res.message and "t = " in res.message and "x = " in res.message
    assert 0 < len(res.time) < int(sc.t_end / 0.001)
    assert np.abs(res.gap).max() <= sc.train.car.z0


# -- the fixed-step integrator ("pieces") against the adaptive one it replaced -----------------

SHORT_ONE_CAR = ("guideway.girders=1", "guideway.lead_in_m=10", "guideway.modes_per_span=3",
                 "guideway.lead_out_m=1", "train.cars=1", "roughness.level='fair'")


def _agreement(sc, new, old):
    """Relative max-gap and DMF differences, and the largest gap difference over the
    samples relative to the peak gap."""
    assert new.status == old.status == "ok"
    np.testing.assert_array_equal(new.time, old.time)
    d_gap = abs(max_gap(sc, new) / max_gap(sc, old) - 1.0)
    d_dmf = abs(dmf(sc, new).max() / dmf(sc, old).max() - 1.0) if not sc.line.rigid else 0.0
    d_series = np.abs(new.gap - old.gap).max() / np.abs(old.gap).max()
    return d_gap, d_dmf, d_series


def test_pieces_matches_rk45_on_a_short_run():
    """The default fixed-step Dormand-Prince 5 on the pieces between roughness knots against
    the former default (RK45, rtol 1e-8) on one car entering one girder (0.9 s: its
    magnets are on the girder from 0.33 s). Bounds: max gap and DMF 1e-4 relative (the
    accuracy asked of the new reference), gap histories 5e-5 of the peak (RK45 at rtol 1e-8
    is itself accurate to about 1e-5 of it; measured here: max gap 1.2e-6, DMF 2e-7,
    history 1.2e-5). It takes fewer right-hand side evaluations (measured 3.1x fewer)."""
    sc = build(*SHORT_ONE_CAR)
    new = solve_reference(sc, t_end=0.9)
    old = solve_reference(sc, method="RK45", t_end=0.9)
    d_gap, d_dmf, d_series = _agreement(sc, new, old)
    assert d_gap < 1e-4 and d_dmf < 1e-4 and d_series < 5e-5
    assert new.info["nfev"] < old.info["nfev"] / 2
    assert new.info["method"].startswith("monolithic pieces")
    assert energy_residual(new) < 1e-3


def test_the_progress_hook_sees_the_safe_points_and_changes_nothing():
    """``progress`` is called at every safe point with the time reached, increasing, from 0
    (the lead-in window) and at the window starts on the line; the solve is the same to the
    last bit with and without it."""
    from maglev.reference import girder_windows
    sc = build(*SHORT_ONE_CAR, "guideway.girders=2")
    seen = []
    with_hook = solve_reference(sc, progress=seen.append)
    plain = solve_reference(sc)
    assert seen[0] == 0.0 and all(np.diff(seen) > 0) and seen[-1] < sc.t_end
    starts = [t0 for t0, *_ in girder_windows(sc, sc.t_end)]
    assert all(any(abs(t - t0) < 1e-12 for t in seen) for t0 in starts)
    for name in ("time", "gap", "current", "midspan", "energy"):
        np.testing.assert_array_equal(getattr(with_hook, name), getattr(plain, name))


def test_piece_grid_holds_every_knot_crossing():
    """No step of the fixed-step method straddles a roughness knot or a support under any
    magnet: every crossing time is a step boundary (to 1e-9 s, the merge tolerance), and no
    step is longer than the largest step."""
    from maglev.reference import _roughness_breaks, piece_grid
    sc = build(*SHORT_ONE_CAR)
    t_end = 1.0
    start, h, jump = piece_grid(sc, t_end, 1.5e-3)
    assert np.all(h > 0) and h.max() <= 1.5e-3 * (1 + 1e-12)
    np.testing.assert_allclose(start[1:], (start + h)[:-1], rtol=0, atol=1e-12)
    bounds = np.append(start, start[-1] + h[-1])
    X = np.concatenate([_roughness_breaks(sc.roughness), np.arange(2) * sc.girder.span_m])
    tk = ((X[None, :] - sc.x_front0 - sc.offsets[:, None]) / sc.V).ravel()
    tk = tk[(tk > 0) & (tk < t_end)]
    assert tk.size > 100
    k = np.searchsorted(bounds, tk)
    gap_to_bound = np.minimum(np.abs(bounds[np.clip(k, 0, bounds.size - 1)] - tk),
                              np.abs(bounds[np.clip(k - 1, 0, bounds.size - 1)] - tk))
    assert gap_to_bound.max() < 1e-9
    # the supports (slope of the mode shapes jumps) start a step that evaluates afresh
    ct = sc.crossing_times()
    ct = ct[ct < t_end]
    assert ct.size and np.all(jump[np.searchsorted(start, ct - 1e-12)])


REFERENCE_CASES = {
    "baseline": ((), None),
    "2-span": (("guideway.girders=2", "guideway.spans_per_girder=2"), None),
    "nonlinear": (("vehicle.magnet='nonlinear'",), None),
    "pid": (('controller.kind="pid"', "guideway.girders=1", "guideway.lead_in_m=20",
             "guideway.lead_out_m=2", "train.cars=1"), None),
    "foreign-law": (("guideway.girders=1", "guideway.lead_in_m=20", "guideway.lead_out_m=2"),
                    "pd"),
}


@pytest.mark.slow        # the RK45 references take minutes each on 2 cores (-m slow)
@pytest.mark.parametrize("case", list(REFERENCE_CASES))
def test_pieces_matches_rk45(case):
    """The new default against the former (RK45, rtol 1e-8) on the cases the co-simulation is
    checked on: baseline, 2-span continuous girders, the nonlinear magnet, the PID and a
    foreign control law (the PD FMU's). Bounds as in the short run: max gap and DMF 1e-4
    relative, gap histories 5e-5 of the peak. Measured (docs/model.md): max gap <= 5.2e-6,
    DMF <= 9.2e-8, histories <= 1.5e-5."""
    sets, law = REFERENCE_CASES[case]
    sc = build(*sets)
    ctrl = None
    if law == "pd":
        from maglev.control.lqg import LinearController
        I = np.eye(3)
        kp, kd, kc, R = 3400.0, 32.0, 3000.0, 12.8
        ctrl = LinearController(Ac=np.zeros((0, 0)), Bc=np.zeros((0, 9)), Cc=np.zeros((3, 0)),
                                Dc=np.hstack([(R + kc) * kp * I, (R + kc) * kd * I, -kc * I]))
    new = solve_reference(sc, ctrl)
    old = solve_reference(sc, ctrl, method="RK45")
    d_gap, d_dmf, d_series = _agreement(sc, new, old)
    assert d_gap < 1e-4 and d_dmf < 1e-4 and d_series < 5e-5
