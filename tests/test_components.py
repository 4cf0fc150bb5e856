"""Tests of maglev.components: the three co-simulation components without any FMI layer."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev import config, scenario
from maglev.components import (MAX_SPANS, ControllerComponent, FmuAdapter, GuidewayComponent,
                               VehicleComponent, component_parameters, foh_matrices)
from maglev.errors import ParameterError, SimulationError
from maglev.moving_force import fryba_midspan_deflection, modal_moving_forces
from maglev.parameters import LOAD_CASES, OperatingPoint, VehicleParams
from maglev.reference import solve_reference

V = 30.0                       # [m/s]


def _guideway(**kw):
    """Smooth, short line: no roughness, 2 simple 25 m girders (unless overridden)."""
    p = dict(girders=2, roughness_level="none", speed=V, roughness_start=-50.0,
             roughness_end=150.0, fade_in_length=0.0)
    p.update(kw)
    return GuidewayComponent(p)


# --------------------------------------------------------------------------------------------
# discretisation
# --------------------------------------------------------------------------------------------

def test_foh_matches_solve_ivp():
    """x(h) = Ad x + G0 u0 + G1 u1 is the exact solution for u(tau) = u0 + u1 tau."""
    rng = np.random.default_rng(3)
    car = VehicleComponent().car
    A = car.A
    B = np.hstack([car.Bv, car.Br, car.Brd])
    x0, u0, u1 = rng.normal(size=13) * 1e-3, rng.normal(size=9), rng.normal(size=9) * 50
    for h in (1e-3, 0.02):
        Ad, G0, G1 = foh_matrices(A, B, h)
        got = Ad @ x0 + G0 @ u0 + G1 @ u1
        sol = solve_ivp(lambda t, x: A @ x + B @ (u0 + u1 * t), (0.0, h), x0, method="DOP853",
                        rtol=1e-13, atol=1e-16)
        ref = sol.y[:, -1]
        # DOP853 at rtol 1e-13 is the limit: agreement to ~1e-11 of each state's scale
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())


def test_expm_against_scipy_and_closed_forms():
    """The components' numpy ``expm`` (Pade 13, scaling and squaring) against
    ``scipy.linalg.expm`` on random matrices of 1-norms from 1e-8 to 30 (single and
    stacked, each matrix its own scaling) and on the vehicle's and controller's augmented
    matrices at the steps a run takes, to 1e-13 of the result's largest entry (1e-12 at norm
    30, where scipy's own error against a 50-digit mpmath result was 9e-15 to 1.4e-14 and this
    one's 4e-16 to 9e-16); and against closed
    forms: a rotation ``[[0, w], [-w, 0]]`` gives ``[[cos, sin], [-sin, cos]]`` (1e-14) and a
    nilpotent Jordan block the truncated series exactly."""
    import scipy.linalg
    from maglev.components.discretisation import expm, hold_matrices

    rng = np.random.default_rng(3)
    for scale in (1e-8, 1e-3, 1.0, 5.0, 30.0):
        tol = 1e-12 if scale > 10 else 1e-13
        A = rng.standard_normal((5, 6, 6))
        A *= scale / np.abs(A).sum(axis=-2).max(axis=-1)[:, None, None]
        A[0] *= 1e-3                         # a stack with different scalings
        ref = np.stack([scipy.linalg.expm(a) for a in A])
        got = expm(A)
        for g, r in zip(got, ref):
            assert np.abs(g - r).max() <= tol * np.abs(r).max(), scale
        assert np.abs(expm(A[2]) - ref[2]).max() <= tol * np.abs(ref[2]).max()
    for w in (0.1, 3.0, 250.0):
        R = expm(np.array([[0.0, w], [-w, 0.0]]))
        np.testing.assert_allclose(R, [[np.cos(w), np.sin(w)], [-np.sin(w), np.cos(w)]],
                                   atol=1e-14 * max(1.0, w))
    N = np.diag([1.0, 1.0, 1.0], 1) * 2.0
    np.testing.assert_allclose(expm(N), np.eye(4) + N + N @ N / 2 + N @ N @ N / 6, rtol=0,
                               atol=1e-15)
    car, ctrl = VehicleComponent(), ControllerComponent()
    for h in (1e-4, 0.002, 0.0072, 0.05):
        for A, B in ((car._Af, car._Bf), (ctrl.lqg.Ac, ctrl._Bxi)):
            A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
            Ad, G = hold_matrices(A, B, h, 3)
            n, m = A.shape[-1], B.shape[-1]
            M = np.zeros((n + 4 * m, n + 4 * m))
            M[:n, :n], M[:n, n:n + m] = A, B
            for j in range(1, 4):
                M[n + (j - 1) * m:n + j * m, n + j * m:n + (j + 1) * m] = np.eye(m)
            E = scipy.linalg.expm(M * h)
            assert np.abs(Ad - E[:n, :n]).max() <= 1e-13 * np.abs(E).max()
            for j in range(4):
                Gj = E[:n, n + j * m:n + (j + 1) * m]
                assert np.abs(G[j] - Gj).max() <= 1e-13 * np.abs(E).max()


def test_foh_batched_oscillators():
    """A stack of 2x2 systems gives the same as each one alone (the guideway's vectorised use)."""
    w = np.array([5.0, 50.0, 500.0])
    A = np.zeros((3, 2, 2)); A[:, 0, 1] = 1.0; A[:, 1, 0] = -w ** 2; A[:, 1, 1] = -0.02 * w
    B = np.zeros((3, 2, 1)); B[:, 1, 0] = 1.0
    Ad, G0, G1 = foh_matrices(A, B, 1e-3)
    for k in range(3):
        a, g0, g1 = foh_matrices(A[k], B[k], 1e-3)
        np.testing.assert_array_equal(Ad[k], a)
        np.testing.assert_array_equal(G1[k], g1)


# --------------------------------------------------------------------------------------------
# vehicle
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("load", ["empty", "normal", "full"])
def test_vehicle_stays_at_equilibrium_at_nominal_voltage(load):
    """Rigid smooth track (surface 0) and the nominal voltages R i0: nothing moves."""
    v = VehicleComponent(load=load)
    op = OperatingPoint.of(VehicleParams.for_load(load))
    for j in range(3):
        v.set_input(f"voltage_{j + 1}", float(op.v0[j]))
    for k in range(2000):
        v.do_step(k * 1e-3, 1e-3)
    o = v.outputs()
    # dv = v - R i0 is exactly 0, so the state stays exactly 0: "round-off" here is none at all
    for j in (1, 2, 3):
        assert abs(o[f"airgap_{j}"] - 0.010) <= 1e-15
        assert o[f"current_{j}"] == pytest.approx(op.i0[j - 1], rel=1e-15)
        assert o[f"force_{j}"] == pytest.approx(op.F0[j - 1], rel=1e-15)
        assert o[f"force_rate_{j}"] == 0.0
    assert o["heave"] == o["pitch"] == o["heave_accel"] == 0.0
    assert v.n_steps == 2000 and v.t == pytest.approx(2.0) and v.status == "ok"
    # the same car one volt off is not in equilibrium (so the test above can fail)
    v.set_input("voltage_1", float(op.v0[0]) + 1.0)
    for k in range(100):
        v.do_step(v.t, 1e-3)
    assert abs(v.output("airgap_1") - 0.010) > 1e-6


def test_vehicle_matches_solve_ivp_second_order():
    """Prescribed smooth surface and voltage, chord rates: error O(h^2) against DOP853."""
    w = 2 * np.pi * 5.0
    shape = np.array([1.0, 0.5, 0.2])
    r = lambda t: 1e-3 * np.sin(w * t) * shape
    rd = lambda t: 1e-3 * w * np.cos(w * t) * shape
    dv = lambda t: 2.0 * np.sin(3.0 * t) * np.ones(3)
    T = 0.3
    car = VehicleComponent().car
    sol = solve_ivp(lambda t, x: car.derivative(x, dv(t), r(t), rd(t)), (0.0, T), np.zeros(13),
                    method="DOP853", rtol=1e-12, atol=1e-15)
    ref = sol.y[:, -1]
    errs = []
    for h in (2e-3, 1e-3):
        v = VehicleComponent()
        for k in range(int(round(T / h))):
            t = k * h
            v.set_inputs(np.concatenate([r(t), (r(t + h) - r(t)) / h, v.v0 + dv(t),
                                         (dv(t + h) - dv(t)) / h, np.zeros(6)]))
            v.do_step(t, h)
        v.set_input("surface_1", r(T)[0]); v.set_input("surface_2", r(T)[1])
        v.set_input("surface_3", r(T)[2])            # the currents follow the surface at T
        errs.append(np.abs(v.x - ref).max() / np.abs(ref).max())
    # piecewise-linear inputs through chords: second order (ratio 4 for h/2; 3.5 allows the
    # higher-order terms); at 1 ms the (open-loop unstable) car is right to 8e-5 measured
    assert errs[0] / errs[1] > 3.5
    assert errs[1] < 2e-4


def test_vehicle_integrates_a_cubic_surface_exactly():
    """The surface as the cubic Hermite through its values and rates at both ends of every
    step (surface, surface_rate, surface_accel, surface_jerk at the step start), the voltage a
    straight line that is exact here: the error against DOP853 falls at order 4 (the Hermite's
    own error; ratio 16 for h/2, > 12 allows the next terms), and the gap read after each step
    without setting anything is the gap at the cubic's end, the true surface there."""
    w = 2 * np.pi * 5.0
    shape = np.array([1.0, 0.5, 0.2])
    r = lambda t: 1e-3 * np.sin(w * t) * shape
    rd = lambda t: 1e-3 * w * np.cos(w * t) * shape
    dv = lambda t: 40.0 * t * np.ones(3)
    T = 0.3
    car = VehicleComponent().car
    sol = solve_ivp(lambda t, x: car.derivative(x, dv(t), r(t), rd(t)), (0.0, T), np.zeros(13),
                    method="DOP853", rtol=1e-13, atol=1e-16)
    ref = sol.y[:, -1]
    errs, gap_errs = [], []
    for h in (4e-3, 2e-3):
        v = VehicleComponent()
        for k in range(int(round(T / h))):
            t = k * h
            r0, r1, d0, d1 = r(t), r(t + h), rd(t), rd(t + h)
            c2 = (3 * (r1 - r0) / h - 2 * d0 - d1) / h          # r0 + d0 s + c2 s^2 + c3 s^3
            c3 = (d0 + d1 - 2 * (r1 - r0) / h) / h ** 2
            v.set_inputs(np.concatenate([r0, d0, v.v0 + dv(t), np.full(3, 40.0), 2 * c2, 6 * c3]))
            v.do_step(t, h)
            o = v.outputs()
            gap = np.array([o[f"airgap_{j}"] for j in (1, 2, 3)])
            x = v.x
            gap_errs.append(np.abs(gap - (v.op.z0 + x[2:5] - r1)).max())
        errs.append(np.abs(v.x - ref).max() / np.abs(ref).max())
    assert errs[0] / errs[1] > 12, errs
    assert max(gap_errs) < 1e-15


def test_vehicle_outputs_and_rates():
    """force_rate and airgap_rate are the derivatives of force and airgap along the motion."""
    v = VehicleComponent()
    rng = np.random.default_rng(1)
    r0, r1 = rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2
    v.set_inputs(np.concatenate([r0, r1, v.v0 + 3.0, np.zeros(9)]))
    v.set_physical_state(rng.normal(size=13) * np.r_[1e-3 * np.ones(5), 1e-2 * np.ones(5),
                                                     np.ones(3)])
    o0 = v.output_vector().copy()
    h = 1e-7
    v.do_step(0.0, h)
    v.set_inputs(np.concatenate([r0 + h * r1, r1, v.v0 + 3.0, np.zeros(9)]))
    o1 = v.output_vector()
    names = v.output_names()
    i = {n: names.index(n) for n in names}
    for j in (1, 2, 3):
        fd_f = (o1[i[f"force_{j}"]] - o0[i[f"force_{j}"]]) / h
        fd_g = (o1[i[f"airgap_{j}"]] - o0[i[f"airgap_{j}"]]) / h
        # forward difference over 1e-7 s: relative error O(h |F''| / |F'|) well below 1e-4
        assert fd_f == pytest.approx(o0[i[f"force_rate_{j}"]], rel=1e-4)
        assert fd_g == pytest.approx(o0[i[f"airgap_rate_{j}"]], rel=1e-4)
        assert o1[i[f"position_{j}"]] - o0[i[f"position_{j}"]] == pytest.approx(v.V * h, rel=1e-6)
    # direct feedthrough: a new surface input moves the gap and, at constant flux, the
    # current at once; the force (the flux) does not move
    before = v.output_vector().copy()
    v.set_input("surface_2", v.u[1] + 1e-3)
    after = v.output_vector()
    assert after[i["airgap_2"]] == pytest.approx(before[i["airgap_2"]] - 1e-3, abs=1e-15)
    assert after[i["current_2"]] - before[i["current_2"]] == pytest.approx(
        -v.op.i0[1] / v.op.z0 * 1e-3, rel=1e-9)
    assert after[i["force_2"]] == before[i["force_2"]]
    # and the physical state is the model's: x' from CarModel equals derivative()
    np.testing.assert_allclose(v.derivative(), v.car.derivative(v.x, v.u[6:9] - v.v0, v.u[0:3],
                                                                v.u[3:6]), rtol=1e-12, atol=1e-12)


def test_vehicle_positions_and_gap_closed_status():
    v = VehicleComponent(initial_position=-100.0, speed=20.0)
    assert v.output("position_1") == pytest.approx(-100.0 + 3.6)
    assert v.output("position_3") == pytest.approx(-100.0 - 3.6)
    v.set_input("surface_1", 0.02)            # surface 20 mm up into the magnet: gap closed
    v.do_step(0.0, 1e-3)
    assert v.status == "gap_closed" and "magnet 1" in v.message and "t = 0.0010 s" in v.message
    # the speed is tunable: the position continues from where it is
    x = v.output("position_1")
    v.set_parameter("speed", 10.0)
    v.do_step(v.t, 0.5)
    assert v.output("position_1") == pytest.approx(x + 5.0)
    with pytest.raises(ParameterError, match="fixed after initialisation"):
        v.set_parameter("bogie_mass", 1.0)


def test_feedthrough_tables_match_the_matrices():
    """FEEDTHROUGH (written into the modelDescription) is exactly the instantaneous dependence."""
    g = _guideway(roughness_level="normal", roughness_start=-60.0)
    g.set_inputs(np.r_[np.full(3, 8e4), np.zeros(9), np.zeros(12), [10.0, 6.4, 2.8],
                       np.full(9, -1e6)])
    for k in range(50):
        g.do_step(k * 1e-3, 1e-3)
    g.set_input("position_4", -20.0)           # on the rough lead-in
    comps = [VehicleComponent(), ControllerComponent(), g]
    for c in comps:
        base = c.output_vector().copy()
        found = {}
        for i, name in enumerate(c.input_names()):
            u = c.u.copy()
            c.set_input(name, u[i] + (1e-3 if not name.startswith("position") else 1e-2))
            changed = np.flatnonzero(c.output_vector() != base)
            for k in changed:
                found.setdefault(c.output_names()[k], set()).add(name)
            c.set_inputs(u)
        declared = {k: set(v) for k, v in c.FEEDTHROUGH.items()}
        # ports 5..12 of the guideway stand off the track: their surface does not move with x
        if isinstance(c, GuidewayComponent):
            declared = {k: v for k, v in declared.items() if int(k.rsplit("_", 1)[1]) <= 4}
        assert found == declared, type(c).__name__


# --------------------------------------------------------------------------------------------
# controller
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("load,preset", [("normal", "paper"), ("full", "robust"),
                                         ("empty", "paper")])
def test_controller_outputs_R_i0_at_nominal(load, preset):
    c = ControllerComponent(load=load, preset=preset)
    op = OperatingPoint.of(VehicleParams.for_load(load))
    for j in (1, 2, 3):
        c.set_input(f"airgap_{j}", op.z0)
        c.set_input(f"current_{j}", float(op.i0[j - 1]))
    for k in range(1000):
        c.do_step(k * 1e-3, 1e-3)
    o = c.outputs()
    for j in (1, 2, 3):
        # gap - z0 is exactly 0, the observer stays exactly at 0: exactly R i0
        assert o[f"voltage_{j}"] == float(op.R * op.i0[j - 1])
        assert o[f"voltage_rate_{j}"] == 0.0
    # off the nominal gap it does react (so the test above can fail)
    c.set_input("airgap_1", op.z0 + 1e-3)
    assert c.output("voltage_rate_1") != 0.0
    c.do_step(c.t, 1e-3)
    assert c.output("voltage_1") != float(op.R * op.i0[0])


def test_controller_matches_solve_ivp_second_order():
    w = 2 * np.pi * 5.0
    shape = np.array([1.0, 0.5, 0.2])
    dz = lambda t: 1e-3 * np.sin(w * t) * shape
    dzd = lambda t: 1e-3 * w * np.cos(w * t) * shape
    c0 = ControllerComponent()
    lqg = c0.lqg
    T = 0.3

    def f(t, x):
        y = np.empty(6); y[0::2] = dz(t); y[1::2] = dzd(t)
        return lqg.Ac @ x + lqg.L @ y
    ref = solve_ivp(f, (0.0, T), np.zeros(13), method="DOP853", rtol=1e-12, atol=1e-15).y[:, -1]
    u_ref = -lqg.G @ ref
    errs = []
    for h in (2e-3, 1e-3):
        c = ControllerComponent()
        for k in range(int(round(T / h))):
            t = k * h
            c.set_inputs(np.concatenate([c.z0 + dz(t), (dz(t + h) - dz(t)) / h, np.zeros(3)]))
            c.do_step(t, h)
        c.set_inputs(np.concatenate([c.z0 + dz(T), dzd(T), np.zeros(3)]))    # the gap at T
        errs.append(np.abs(c.output_vector()[:3] - c.v0 - u_ref).max() / np.abs(u_ref).max())
    assert errs[0] / errs[1] > 3.5          # second order (4 for h/2)
    assert errs[1] < 1e-3


def test_controller_voltage_rate_is_the_derivative():
    c = ControllerComponent()
    rng = np.random.default_rng(2)
    g0, gd = 0.01 + rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2
    c.set_inputs(np.r_[g0, gd, np.zeros(3)])
    c.set_observer_state(rng.normal(size=13) * 1e-4)
    v0, vr = c.output_vector()[:3].copy(), c.output_vector()[3:].copy()
    h = 1e-7
    c.do_step(0.0, h)
    c.set_inputs(np.r_[g0 + h * gd, gd, np.zeros(3)])       # the gap at the step end
    # forward difference over 1e-7 s against the exact rate
    np.testing.assert_allclose((c.output_vector()[:3] - v0) / h, vr, rtol=1e-4)
    # the observer is the LQG's: x_hat' = Ac x_hat + L y
    y = np.empty(6); y[0::2] = g0 + h * gd - c.z0; y[1::2] = gd
    xd = c.lqg.Ac @ c.xh + c.lqg.L @ y
    np.testing.assert_allclose(c.output_vector()[3:], -c.lqg.G @ xd, rtol=1e-12)


def test_controller_tuning_redesigns():
    c = ControllerComponent()
    G_paper = c.lqg.G.copy()
    c.set_parameter("preset", "robust")
    assert not np.allclose(c.lqg.G, G_paper)
    assert c.lqg.is_stable()
    with pytest.raises(ParameterError):
        c.set_parameter("softness", 2.0)
    assert c.params["softness"] == -1.0 and c.lqg.is_stable()


# --------------------------------------------------------------------------------------------
# guideway
# --------------------------------------------------------------------------------------------

def test_guideway_constant_moving_forces_match_modal_solution():
    """Constant forces crossing two girders at constant speed vs maglev.moving_force."""
    F = np.array([8.1e4, 8.1e4, 8.1e4, 9e4])
    off = np.array([-1.0, -4.6, -8.2, -14.5])            # positions at t = 0 [m]
    T = 2.2                                               # until the last force has left girder 1
    out = {}
    for h in (2e-3, 1e-3):
        g = _guideway(damping_ratio=0.02)
        n = int(round(T / h))
        mid = np.empty((n + 1, 2))
        g.set_inputs(np.r_[F, np.zeros(8), np.zeros(12), off, np.full(8, -1e6)])
        for k in range(n + 1):
            g.set_inputs(np.r_[F, np.zeros(8), np.zeros(12), off + V * k * h, np.full(8, -1e6)])
            mid[k] = g.output_vector()[24:26]
            if k < n:
                g.do_step(k * h, h)
        out[h] = mid
    t = np.arange(int(round(T / 1e-3)) + 1) * 1e-3
    modes = g.line.modes
    ref = np.column_stack([modal_moving_forces(modes, F, off, V, t, [12.5], 0.02, x0=0.0)[:, 0],
                           modal_moving_forces(modes, F, off, V, t, [12.5], 0.02, x0=25.0)[:, 0]])
    scale = np.abs(ref).max()
    e1 = np.abs(out[1e-3] - ref).max() / scale
    e2 = np.abs(out[2e-3] - ref[::2]).max() / scale
    # the only approximation is the modal force taken linear in time over a step: phi(x(t))
    # has curvature (k pi V / L)^2, a relative error of (k pi V h / L)^2 / 12 on the forcing,
    # 1e-6 for mode 1 at 1 ms; measured 5e-6 (the kinks where forces enter and leave)
    assert e1 < 2e-5
    assert e2 / e1 > 3.5                     # second order
    assert np.abs(out[1e-3][:, 1]).max() > 0.5 * scale    # girder 2 is loaded too


def test_guideway_single_force_matches_fryba():
    P = 1e5
    g = _guideway(girders=1, damping_ratio=0.0, modes_per_span=20)
    gp = g.girder
    h, n = 1e-3, 1000                             # 25 m at 30 m/s: 0.83 s on the span
    mid = []
    for k in range(n):
        g.set_input("force_1", P)
        g.set_input("position_1", V * k * h)
        mid.append(g.output("midspan_1"))
        g.do_step(k * h, h)
    t = np.arange(n) * h
    ref = fryba_midspan_deflection(t, P, V, gp.span_m, gp.EI, gp.mass_per_length, n_terms=20)
    # same 20 modes; the step error as in the test above: measured 1.3e-5 of the peak
    np.testing.assert_allclose(mid, ref, rtol=0, atol=4e-5 * np.abs(ref).max())


def test_guideway_unused_ports_rigid_and_errors():
    g = _guideway(roughness_level="normal")
    o = g.outputs()
    # ports at -1e6 m (the default) carry nothing and see a zero surface
    assert all(o[f"surface_{k}"] == 0.0 and o[f"surface_rate_{k}"] == 0.0 for k in range(1, 13))
    for k in range(10):
        g.do_step(k * 1e-3, 1e-3)
    assert np.all(g.q == 0.0)
    # 2 girders of 1 span: midspans 3..60 do not exist and read 0
    g.set_inputs(np.r_[np.full(12, 1e5), np.zeros(12), np.full(12, 12.5)])
    g.do_step(0.01, 1e-3)
    m = g.output_vector()[24:]
    assert m[0] > 0 and np.all(m[2:] == 0.0) and m.size == MAX_SPANS
    # a port beyond roughness_end: a clear error naming it, the state untouched
    q = g.q.copy()
    g.set_input("position_7", 149.99)
    with pytest.raises(SimulationError, match=r"port 7 .*beyond roughness_end = 150"):
        g.do_step(0.011, 1e-3)
    np.testing.assert_array_equal(g.q, q)
    with pytest.raises(ParameterError, match=f"exceeds the {MAX_SPANS} midspan outputs"):
        _guideway(girders=MAX_SPANS // 3 + 1, spans_per_girder=3)
    with pytest.raises(ParameterError, match="unknown parameter 'span_m'"):
        _guideway(span_m=30.0)
    # rigid ground: the surface is the roughness alone
    r = _guideway(rigid=True, roughness_level="poor")
    r.set_input("position_1", 40.0)
    z, s = r.roughness.z_slope(np.array([40.0]))
    assert r.output("surface_1") == z[0] and r.output("surface_rate_1") == V * s[0]
    assert r.line.n_q == 0 and r.output("midspan_1") == 0.0


def _twin_with_positions(g, x):
    """A guideway in the state of ``g`` with its ports set explicitly to ``x`` at ``g.t``."""
    twin = _guideway(roughness_level="normal")
    twin.set_state(g.get_state())
    twin.set_inputs(x, index=np.arange(24, 36))
    return twin


def test_inputs_follow_their_derivatives_until_set_again():
    """An input with derivative inputs follows its Taylor polynomial from where and when it was
    set: after two steps without a set, the vehicle's surface is the cubic in its rate, second
    and third derivatives and its rate that cubic's derivative, its voltage the line along
    its rate, the controller's gap the line along the gap rate; inputs without derivatives
    (the current) are held. The outputs are those of a twin set to the moved values (to 1e-12
    of their size). Setting a part restarts that part's clock only; the state carries them."""
    v = VehicleComponent()
    rng = np.random.default_rng(3)
    u = np.concatenate([rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2, v.v0 + 2.0,
                        np.full(3, 50.0), rng.normal(size=3) * 0.5, rng.normal(size=3) * 20.0])
    v.set_inputs(u)
    h = 3e-3
    v.do_step(0.0, h)
    v.do_step(h, h)
    t = 2 * h
    r, rd, acc, jerk = u[0:3], u[3:6], u[12:15], u[15:18]
    np.testing.assert_allclose(v.u[0:3], r + rd * t + acc * t ** 2 / 2 + jerk * t ** 3 / 6,
                               rtol=1e-13, atol=0)
    np.testing.assert_allclose(v.u[3:6], rd + acc * t + jerk * t ** 2 / 2, rtol=1e-13)
    np.testing.assert_allclose(v.u[12:15], acc + jerk * t, rtol=1e-13)
    np.testing.assert_allclose(v.u[6:9], u[6:9] + 50.0 * t, rtol=1e-15)
    twin = VehicleComponent()
    x = v.x
    twin.set_inputs(v.u.copy())
    twin.set_physical_state(x)
    keep = np.ones(v.output_vector().size, bool)
    keep[15:18] = False                      # the positions: the twin is at t = 0
    np.testing.assert_allclose(v.output_vector()[keep], twin.output_vector()[keep], rtol=1e-12,
                               atol=1e-15)
    # a new voltage restarts the voltage's line only
    v.set_inputs(np.r_[v.v0, np.zeros(3)], index=np.arange(6, 12))
    v.do_step(t, h)
    np.testing.assert_allclose(v.u[6:9], v.v0, rtol=0, atol=0)
    t3 = 3 * h
    np.testing.assert_allclose(v.u[0:3], r + rd * t3 + acc * t3 ** 2 / 2 + jerk * t3 ** 3 / 6,
                               rtol=1e-13)
    # the controller's gap along its rate; the rate and the current held
    c = ControllerComponent()
    y = np.r_[c.z0 + np.array([1e-3, -2e-3, 5e-4]), [0.01, -0.02, 0.03], np.full(3, 13.0)]
    c.set_inputs(y)
    c.do_step(0.0, h)
    np.testing.assert_allclose(c.u[0:3], y[0:3] + y[3:6] * h, rtol=1e-15)
    np.testing.assert_array_equal(c.u[3:9], y[3:9])
    # the state carries the clocks: a restored copy moves the same way
    w = VehicleComponent()
    w.set_state(v.get_state())
    w.do_step(v.t, h)
    v.do_step(v.t, h)
    np.testing.assert_array_equal(w.u, v.u)
    np.testing.assert_array_equal(w.output_vector(), v.output_vector())


def test_guideway_ports_move_at_the_train_speed_until_set_again():
    """A port set to x at t_s is at x + V (t - t_s) until set again (an unused one stays put):
    the outputs after a step, and after a set of the forces alone, equal those of the same
    state with the ports set at the moved positions. Tolerance 1e-15 m: the two positions
    differ by round-off (x + V h against x + V (t - t_s)), which moves the roughness term by
    its slope (< 1e-2) times ~1e-14 m; the mode shapes are shared (POSITION_MATCH)."""
    g = _guideway(roughness_level="normal")
    x0 = np.full(12, -1e6)
    x0[:6] = [10.0, 18.5, 27.0, 36.0, 44.5, 53.0]
    g.set_inputs(np.r_[np.full(6, 1e5), np.zeros(6), np.zeros(12), x0])
    h = 2e-3
    for k in range(3):
        g.do_step(k * h, h)
    moved = x0.copy()
    moved[:6] += V * 3 * h
    np.testing.assert_allclose(g.u[24:36], moved, rtol=0, atol=1e-12)
    assert np.all(g.u[30:36] == -1e6)                   # unused ports stay put
    np.testing.assert_allclose(g.output_vector(), _twin_with_positions(g, moved).output_vector(),
                               rtol=0, atol=1e-15)
    # setting only the forces does not stop the ports
    g.set_inputs(np.full(6, 2e5), index=np.arange(6))
    g.do_step(3 * h, h)
    moved[:6] += V * h
    np.testing.assert_allclose(g.u[24:36], moved, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.output_vector(), _twin_with_positions(g, moved).output_vector(),
                               rtol=0, atol=1e-15)
    # and the FMU adapter passes on only what was set: the same through fmi2SetReal's path
    a = FmuAdapter(GuidewayComponent)
    for name, value in dict(girders=2, roughness_level="normal", speed=V, roughness_start=-50.0,
                            roughness_end=150.0, fade_in_length=0.0).items():
        a.set(a.index[name], value)
    a.initialize()
    pos = [a.index[f"position_{k}"] for k in range(1, 7)]
    a.set_many(pos, x0[:6].tolist())
    a.do_step(0.0, h)
    a.set_many([a.index[f"force_{k}"] for k in range(1, 7)], [1e5] * 6)
    a.do_step(h, h)
    np.testing.assert_allclose(a.comp.u[24:30], x0[:6] + 2 * V * h, rtol=0, atol=1e-12)
    assert a.get_many(pos) == x0[:6].tolist()           # the inputs read back as they were set


def test_component_parameters_reproduce_the_scenario():
    cfg = config.merge(config.defaults(), {"guideway": {"girders": 3, "spans_per_girder": 2},
                                           "train": {"load": "full", "speed_kmh": 80.0}})
    sc = scenario.build(cfg)
    P = component_parameters(sc)
    g = GuidewayComponent(P["guideway"])
    np.testing.assert_array_equal(g.line.omega, sc.line.omega)
    x = np.linspace(sc.x_front0 - 5.0, sc.roughness.x_end, 12)
    g.set_inputs(np.r_[np.zeros(24), x])
    np.testing.assert_array_equal(g.output_vector()[:12], sc.roughness.z(x))
    cars = [VehicleComponent(p) for p in P["vehicle"]]
    assert cars[0].car.params == sc.train.car
    assert cars[0].car.params.m_c == LOAD_CASES["full"]
    for t in (0.0, 3.7):
        pos = np.concatenate([[c._xc(t) + a for a in c.a] for c in cars])
        np.testing.assert_allclose(pos, sc.positions(t), rtol=0, atol=1e-12)
    ctl = ControllerComponent(P["controller"][0])
    assert ctl.weights() == sc.weights


def _cosim(P, h, T, iterations):
    """One car on the guideway: a Jacobi-type master, ``iterations`` = 0 for the explicit one.

    Explicit: at each communication point the rates are the instantaneous rate outputs. Iterated:
    each step is repeated (state restore) with the rates set to the chords of the step's end
    values. The data flow follows the feedthrough: position -> surface -> airgap -> voltage.
    """
    gw = GuidewayComponent(P["guideway"])
    veh = VehicleComponent(P["vehicle"][0])
    ctl = ControllerComponent(P["controller"][0])

    def put(c, sl, v):
        c.set_inputs(v, index=np.arange(c.u.size)[sl])

    def exchange():
        put(gw, slice(24, 27), veh.output_vector()[15:18])
        go = gw.output_vector()
        put(veh, slice(0, 6), np.r_[go[0:3], go[12:15]])
        o = veh.output_vector()
        put(gw, slice(0, 3), o[9:12])
        put(gw, slice(12, 15), o[12:15])
        put(ctl, slice(0, 9), o[0:9])
        co = ctl.output_vector()
        put(veh, slice(6, 12), np.r_[co[0:3], co[3:6]])

    n = int(round(T / h))
    gaps, mids = [], []
    for k in range(n + 1):
        t = k * h
        exchange()
        gaps.append(veh.output_vector()[0:3] - veh.op.z0)
        mids.append(gw.output_vector()[24])
        if k == n:
            break
        s0 = [c.get_state() for c in (gw, veh, ctl)]
        for it in range(iterations):
            u0 = [c.u.copy() for c in (gw, veh, ctl)]    # the inputs at t
            for c in (gw, veh, ctl):
                c.do_step(t, h)
            exchange()                                   # the end values
            f1, s1 = gw.u[0:3].copy(), veh.u[0:3].copy()
            g1, v1 = ctl.u[0:3].copy(), veh.u[6:9].copy()
            for c, st, u in zip((gw, veh, ctl), s0, u0):
                c.set_state(st)
                c.set_inputs(u)
            put(gw, slice(12, 15), (f1 - gw.u[0:3]) / h)
            put(veh, slice(3, 6), (s1 - veh.u[0:3]) / h)
            put(veh, slice(9, 12), (v1 - veh.u[6:9]) / h)
            put(ctl, slice(3, 6), (g1 - ctl.u[0:3]) / h)
        for c in (gw, veh, ctl):
            c.do_step(t, h)
    return np.array(gaps), np.array(mids)


def test_coupled_components_reproduce_the_reference():
    """The components coupled by a master reproduce the monolithic ODE, to second order.

    One car, one girder, no roughness, a short lead-in: the car runs 0.65 s, its magnets
    cross onto the girder at t = 0.33, 0.45 and 0.57 s. Both the explicit master
    (instantaneous rates as slopes) and the iterated one (chord slopes) are second order: the
    flux state of the vehicle and the xi state of the controller keep the held rates out of
    the integration.
    """
    cfg = config.merge(config.defaults(), {"train": {"cars": 1},
                                           "guideway": {"girders": 1, "lead_in_m": 10.0},
                                           "roughness": {"level": "none"}})
    sc = scenario.build(cfg)
    P = component_parameters(sc)
    T = 0.65
    ref = solve_reference(sc, sample_step=5e-4, t_end=T)
    errs = {}
    for iterations in (0, 3):
        for h in (1e-3, 5e-4):
            gaps, mids = _cosim(P, h, T, iterations)
            st = int(round(h / 5e-4))
            errs[iterations, h] = (
                np.abs(gaps - ref.gap[::st]).max() / np.abs(ref.gap).max(),
                np.abs(mids - ref.midspan[::st, 0]).max() / np.abs(ref.midspan).max())
    # measured at 1 ms, relative to the peaks: explicit gap 5.9e-4, midspan 8e-6; iterated
    # gap 2.6e-4, midspan 6.6e-6; halving h divides the gap error by 4.0 and the midspan
    # error by 3.2-3.3 (it carries the guideway's own step error where forces cross supports)
    for it in (0, 3):
        e1, e2 = errs[it, 1e-3], errs[it, 5e-4]
        assert e1[0] < 2e-3 and e1[1] < 5e-5, (it, e1)
        assert e1[0] / e2[0] > 3.5 and e1[1] / e2[1] > 2.5, (it, e1, e2)


# --------------------------------------------------------------------------------------------
# state round trip
# --------------------------------------------------------------------------------------------

def _drive(c, k):
    """Deterministic, varied inputs for step k (so the state really moves)."""
    rng = np.random.default_rng(k)
    u = c.u.copy()
    if isinstance(c, VehicleComponent):
        u[0:6] = rng.normal(size=6) * 1e-4
        u[6:9] = c.v0 + rng.normal(size=3)
    elif isinstance(c, ControllerComponent):
        u[0:6] = 0.01 + rng.normal(size=6) * 1e-4
    else:
        u[0:6] = 8e4 + rng.normal(size=6) * 1e3
        u[24:30] = np.array([10.0, 6.4, 2.8, -3.1, -6.7, -10.3]) + V * c.t
    c.set_inputs(u)


@pytest.mark.parametrize("make", [VehicleComponent, ControllerComponent,
                                  lambda: _guideway(roughness_level="normal")],
                         ids=["vehicle", "controller", "guideway"])
def test_state_round_trip_is_bit_for_bit(make):
    c = make()
    h = 1e-3
    for k in range(20):
        _drive(c, k)
        c.do_step(c.t, h)
    s = c.get_state()
    runs = []
    for rep in range(3):                       # the saved state is reusable
        if rep:
            c.set_state(s)
        outs = []
        for k in range(20, 45):
            _drive(c, k)
            c.do_step(c.t, h)
            outs.append(c.output_vector().copy())
        runs.append((np.array(outs), c.t, c.n_steps))
    assert np.abs(runs[0][0]).max() > 0
    for r in runs[1:]:
        assert np.array_equal(r[0], runs[0][0]) and r[1] == runs[0][1] and r[2] == runs[0][2]
    # get_state is a deep copy: stepping on does not change the saved arrays
    assert s["n_steps"] == 20 and not np.shares_memory(s["u_set"], c.u_set)


def test_adapter_value_references_and_state():
    """The FMU glue: values by index, outputs cached, fixed parameters refused after init."""
    logs = []
    a = FmuAdapter(VehicleComponent, log=lambda m, lvl: logs.append((lvl, m)))
    vr = a.index
    a.set(vr["load"], "full")
    a.initialize()
    assert a.comp.car.params.m_c == LOAD_CASES["full"]
    f = a.get(vr["force_1"])
    assert f == pytest.approx(a.comp.op.F0[0])
    a.set_many([vr["surface_1"]], [1e-3])
    assert a.get_many([vr["airgap_1"]])[0] == pytest.approx(0.009)
    a.set(vr["load"], "empty")                  # fixed: refused, logged
    assert logs and logs[-1][0] == "error" and a.values[vr["load"]] == "full"
    s = a.get_state()
    assert a.do_step(0.0, 1e-3)
    y = a.get_many(range(a.o0, a.o1))
    a.set_state(s)
    assert a.do_step(0.0, 1e-3) and a.get_many(range(a.o0, a.o1)) == y
