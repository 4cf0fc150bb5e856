"""Monolithic reference solve: an independent assembly of the coupling, energy balance,
quasi-static limit of the DMF, mode-count convergence of the baseline."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev import config, scenario
from maglev.controller import design_lqg, lqg_as_linear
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
    both integrated tightly (RK45, rtol 1e-9 for the naive one). Agreement to 1e-4 of the
    peak says the vectorised coupling (car ordering, mode indexing, feedthrough) is right: a
    wrong index or sign gives errors of order 1. The reference's own rtol of 1e-8 leaves
    about 1e-5 of the peak in the gap histories (measured against DOP853 at rtol 1e-11)."""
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
