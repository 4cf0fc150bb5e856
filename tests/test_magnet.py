"""The nonlinear magnet (``[vehicle] magnet = "nonlinear"``): its operating point and
linearisation, the vehicle's integration of it against an independent ODE solve, the linear
limit, the second-order agreement with the linear magnet, the FMU, the reference."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev import config, scenario
from maglev.components import VehicleComponent, component_parameters
from maglev.constants import MU0
from maglev.errors import ParameterError
from maglev.parameters import OperatingPoint, VehicleParams

#: a short run on firm ground, so that the roughness is the only disturbance: one car, two
#: girders' length, 40 m lead-in (3.5 s)
RIGID = ("train.cars=1", "guideway.girders=2", "guideway.rigid=true", "guideway.lead_in_m=40")


def physical_rhs(car, r_fn, v_fn):
    """x' of one car with the exact magnet, in the physical current and gap (independent of
    the vehicle's flux form): F = mu0 N^2 A i^2 / (4 z^2), d(L(z) i)/dt = v - R i."""
    op, p = car.op, car.params
    c = MU0 * p.N ** 2 * p.A

    def rhs(t, x):
        r, rd = r_fn(t)
        dv = v_fn(t)
        xd = car.derivative(x, dv, r, rd)
        zb, zbd, di = x[2:5], x[7:10], x[10:13]
        z, i = op.z0 + zb - r, op.i0 + di
        F = c * i * i / (4 * z * z)
        # replace the linear force increment by the exact one
        xd[7:10] += (op.k_i * di - op.k_z * (zb - r) - (F - op.F0)) / p.m_b
        L = c / (2 * z)
        xd[10:13] = (op.R * op.i0 + dv - op.R * i + c / (2 * z * z) * (zbd - rd) * i) / L
        return xd
    return rhs


def test_operating_point_linearises_the_magnet():
    """F(i, z) = mu0 N^2 A i^2 / (4 z^2) carries F0 at (i0, z0); its central differences are
    k_i and -k_z, L(z0) = L0, and the coil's back-emf coefficient d(L i)/dz at (i0, z0) is
    -L0 i0 / z0 (the linear model's L0 (i0/z0) dz'). Differences at 1e-6 relative steps:
    truncation 1e-12, rounding 1e-10 relative; bound 1e-8."""
    car = VehicleParams()
    op = OperatingPoint.of(car)
    c = MU0 * car.N ** 2 * car.A
    F = lambda i, z: c * i ** 2 / (4 * z ** 2)
    Lz = lambda z: c / (2 * z)
    i0, z0 = op.i0[0], op.z0
    di, dz = 1e-6 * i0, 1e-6 * z0
    assert F(i0, z0) == pytest.approx(op.F0[0], rel=1e-12)
    assert (F(i0 + di, z0) - F(i0 - di, z0)) / (2 * di) == pytest.approx(op.k_i[0], rel=1e-8)
    assert -(F(i0, z0 + dz) - F(i0, z0 - dz)) / (2 * dz) == pytest.approx(op.k_z[0], rel=1e-8)
    assert Lz(z0) == pytest.approx(op.L0, rel=1e-12)
    dLi = (Lz(z0 + dz) - Lz(z0 - dz)) * i0 / (2 * dz)
    assert dLi == pytest.approx(-op.L0 * i0 / z0, rel=1e-8)


def _drive(magnet, h, n, amp=2e-3):
    """The vehicle component alone, surface cubics and voltage lines as inputs (scaled by
    ``amp``, strong: 1.1 mm gap and 27 % of i0 current swings at amp = 2e-3), stepped n times."""
    v = VehicleComponent({"magnet": magnet})
    rc = amp * np.array([[1.0, 0.3, -40.0, 300.0], [-0.5, 0.8, 30.0, -100.0], [0.2, -0.4, 10., 200.]])
    vc = (amp / 2e-3) * np.array([[30.0, 800.0], [-20.0, 500.0], [10.0, -900.0]])
    v.set_inputs(np.concatenate([rc[:, 0], rc[:, 1], v.v0 + vc[:, 0], vc[:, 1], rc[:, 2], rc[:, 3]]))

    def r_fn(t):
        return (rc[:, 0] + rc[:, 1] * t + rc[:, 2] * t * t / 2 + rc[:, 3] * t ** 3 / 6,
                rc[:, 1] + rc[:, 2] * t + rc[:, 3] * t * t / 2)

    def v_fn(t):
        return vc[:, 0] + vc[:, 1] * t
    x0 = v.x.copy()
    for k in range(n):
        v.do_step(k * h, h)
    return v, x0, r_fn, v_fn


def test_nonlinear_vehicle_step_matches_an_ode_solve():
    """The vehicle's nonlinear step (exact linear part, the quadratic remainder on its
    quadratic through tau = 0, h/2, h) against DOP853 at rtol 1e-12 of the physical-form
    equations over 60 ms: at the 6 ms step the gaps and currents agree to 1e-6 of their
    swing (measured 1.3e-7 and 5.5e-8: far below the co-simulation's 3e-3 max-gap error),
    and the error falls by 2^4 per halving of the step (fourth order; ratio > 12, measured
    16.0 and 16.0). The outputs (current, force, force rate) follow the state exactly."""
    errs = []
    for h in (0.006, 0.003, 0.0015):
        v, x0, r_fn, v_fn = _drive("nonlinear", h, int(round(0.06 / h)))
        sol = solve_ivp(physical_rhs(v.car, r_fn, v_fn), (0, 0.06), x0, method="DOP853",
                        rtol=1e-12, atol=1e-15)
        xe, x = sol.y[:, -1], v.x
        errs.append(max(np.abs(x[2:5] - xe[2:5]).max() / np.abs(xe[2:5]).max(),
                        np.abs(x[10:13] - xe[10:13]).max() / np.abs(xe[10:13]).max()))
        if h == 0.006:
            o = v.outputs()
            op, car = v.op, v.car
            r, rd = r_fn(0.06)
            z = op.z0 + x[2:5] - r
            i = op.i0 + x[10:13]
            c = 2 * op.L0 * op.z0
            F = c * i * i / (4 * z * z)
            np.testing.assert_allclose([o[f"current_{j}"] for j in (1, 2, 3)], i, rtol=1e-12)
            np.testing.assert_allclose([o[f"force_{j}"] for j in (1, 2, 3)], F, rtol=1e-12)
            # dF/dt = dF/di i' + dF/dz z' with i' from the physical rhs
            xd = physical_rhs(car, r_fn, v_fn)(0.06, x)
            Fd = c * i / (2 * z * z) * xd[10:13] - c * i * i / (2 * z ** 3) * (x[7:10] - rd)
            np.testing.assert_allclose([o[f"force_rate_{j}"] for j in (1, 2, 3)], Fd,
                                       rtol=1e-9, atol=1e-9 * np.abs(Fd).max())
            np.testing.assert_allclose(v.derivative(), xd, rtol=1e-9, atol=1e-9 * np.abs(xd).max())
    assert errs[0] < 1e-6
    assert errs[0] / errs[1] > 12 and errs[1] / errs[2] > 12


def test_tiny_disturbance_gives_the_linear_model():
    """At an amplitude 1e-6 of the above (nm gaps, uA currents) the nonlinear and the linear
    vehicle agree to 1e-5 relative (the remainder is O(amplitude / z0) relative: 1e-7 here;
    1e-5 leaves room for rounding). The physical state round-trips through the flux form."""
    a, _, _, _ = _drive("nonlinear", 0.006, 10, amp=2e-9)
    b, _, _, _ = _drive("linear", 0.006, 10, amp=2e-9)
    xa, xb = a.x, b.x
    assert np.abs(xa - xb).max() < 1e-5 * np.abs(xb).max()
    # the outputs' deviations from the static ones (z0, 0, i0, F0, ...), group by group of 3
    static = VehicleComponent().output_vector()
    oa, ob = a.output_vector(), b.output_vector()
    for g in range(0, 15, 3):
        dev = np.abs(ob[g:g + 3] - static[g:g + 3]).max()
        assert np.abs(oa[g:g + 3] - ob[g:g + 3]).max() < 1e-5 * dev
    np.testing.assert_array_equal(oa[15:18], ob[15:18])          # positions
    x = a.x
    a.set_physical_state(x)
    np.testing.assert_allclose(a.x, x, rtol=1e-13, atol=1e-22)


class _Scaled:
    """The guideway component's roughness (:class:`maglev.roughness.ZeroBefore`) times ``k``."""

    def __init__(self, roughness, k):
        self.roughness, self.k = roughness, k

    def z_slope_array(self, x):
        z, s = self.roughness.z_slope_array(x)
        return self.k * z, self.k * s


def cosim_scaled(sets, scale, magnet, fmus=None):
    """In-process co-simulation (gauss-seidel, 6 ms; the FMUs' components) with the guideway's
    roughness scaled by ``scale``."""
    from orchestrator.cosim.master import make_master
    from orchestrator.cosim.system import CosimSystem

    sc = scenario.build(config.load(None, list(sets) + [f'vehicle.magnet="{magnet}"']))
    system = CosimSystem(sc, fmus)
    if scale != 1.0:
        gw = system.guideway.comp
        gw.roughness = _Scaled(gw.roughness, scale)
    try:
        return sc, make_master("gauss-seidel", system).run(sc.t_end)
    finally:
        system.terminate()


def test_agreement_is_second_order_in_the_roughness():
    """On firm ground (roughness the only disturbance) the nonlinear and the linear magnet
    differ by max |dz_nl - dz_lin| that shrinks 4x when the roughness is halved: second
    order (ratio in [3.6, 4.4]; measured 4.04 and 4.02 here, 4.05 and 4.02 with the reference).
    At normal roughness the difference is 3.5 % of the 3.4 mm peak gap (the linear limit of a
    tiny disturbance: test_tiny_disturbance_gives_the_linear_model)."""
    d, peak = [], []
    for k in (1.0, 0.5, 0.25):
        _, lin = cosim_scaled(RIGID, k, "linear")
        _, nl = cosim_scaled(RIGID, k, "nonlinear")
        assert lin.status == nl.status == "ok"
        d.append(np.abs(nl.gap - lin.gap).max())
        peak.append(np.abs(lin.gap).max())
    assert 3.6 < d[0] / d[1] < 4.4 and 3.6 < d[1] / d[2] < 4.4
    assert 0.01 < d[0] / peak[0] < 0.1


def test_nonlinear_fmu_is_the_component(fmus):
    """The vehicle FMU with ``magnet = "nonlinear"`` (set from the configuration through
    ``component_parameters``, which the SSP export binds too) gives the same run as the in-process components: gaps to 1e-12
    of the peak (the same Python code; only the FMI transport differs). The default run's
    vehicle is linear."""
    sets = RIGID[:3] + ("guideway.girders=1", "guideway.lead_in_m=20")
    sc, a = cosim_scaled(sets, 1.0, "nonlinear", fmus=fmus)
    _, b = cosim_scaled(sets, 1.0, "nonlinear")
    _, c = cosim_scaled(sets, 1.0, "linear")
    from orchestrator.fmu.ssp import component_table
    assert component_parameters(sc)["vehicle"][0]["magnet"] == "nonlinear"
    # the SSP export binds the same parameter set
    assert {i: p for i, _, p in component_table(sc)}["car1"]["magnet"] == "nonlinear"
    np.testing.assert_allclose(a.gap, b.gap, rtol=0, atol=1e-12 * np.abs(b.gap).max())
    assert np.abs(a.gap - c.gap).max() > 1e-3 * np.abs(c.gap).max()
    np.testing.assert_allclose(a.pitch_accel, b.pitch_accel, rtol=0,
                               atol=1e-12 * np.abs(b.pitch_accel).max())


def test_bad_magnet_value_is_refused():
    """A magnet model that does not exist: one line naming the key and the allowed values,
    exit 2 (CLI), ParameterError (library, the component too)."""
    with pytest.raises(ParameterError, match="vehicle.magnet"):
        config.load(None, ['vehicle.magnet="quadratic"'])
    with pytest.raises(ParameterError, match="magnet"):
        VehicleComponent({"magnet": "quadratic"})
    p = subprocess.run([sys.executable, "-m", "orchestrator", "reference", "--set",
                        "vehicle.magnet=quadratic"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "vehicle.magnet" in lines[0] and "nonlinear" in lines[0]
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_reference_agreement_order_and_cosim_convergence():
    """The monolithic reference with the nonlinear magnet (its own, physical-form equations):
    the 4x shrink of the difference when the roughness is halved (firm ground), and the
    co-simulation with the nonlinear vehicle (at the defaults of run) matching it to the
    linear co-simulation's accuracy (max-gap error < 0.5 %)."""
    from maglev.metrics import max_gap
    from maglev.reference import solve_reference

    class Scaled:
        def __init__(self, p, k):
            self.p, self.k, self.x_end = p, k, p.x_end

        def z_slope(self, x):
            z, s = self.p.z_slope(x)
            return self.k * z, self.k * s

        def peak(self):
            return self.k * self.p.peak()

    d = []
    for k in (1.0, 0.5):
        res = {}
        for mag in ("linear", "nonlinear"):
            sc = scenario.build(config.load(None, list(RIGID)))
            sc.roughness = Scaled(sc.roughness, k)
            res[mag] = solve_reference(sc, magnet=mag, sample_step=0.002)
        d.append(np.abs(res["nonlinear"].gap - res["linear"].gap).max())
    assert 3.6 < d[0] / d[1] < 4.4
    # the co-simulation at the defaults of run (gauss-seidel at 6 ms met the bound before the
    # calibration; at the calibrated defaults it is -0.52 % off, as on the linear baseline)
    from orchestrator.cosim.run import cosimulate
    sc = scenario.build(config.load(None, list(RIGID) + ['vehicle.magnet="nonlinear"']))
    cos, _, _ = cosimulate(sc, in_process=True)
    ref = solve_reference(sc)
    assert max_gap(sc, cos) == pytest.approx(max_gap(sc, ref), rel=5e-3)


@pytest.mark.slow
def test_differences_on_the_baseline_and_softer_girders():
    """The co-simulated figures of docs/model.md ("Nonlinear magnet", at the calibrated
    defaults; in process, the FMUs' components, gauss-seidel 6 ms): max |dz_nl - dz_lin|
    0.43 mm on the baseline (DR 1500) and 0.80 mm at DR 1000 (within 3 %: the figures are
    rounded to 2 digits, the co-simulation reproduces them bit for bit); at DR 500 both
    runs fail, the nonlinear one first (t = 5.236 s, a gap beyond twice the nominal; the
    linear one touches the rail at 5.692 s)."""
    expected = {1500: 0.43, 1000: 0.80}
    for dr, d_mm in expected.items():
        runs = {m: cosim_scaled([f"guideway.deflection_ratio={dr}"], 1.0, m)[1]
                for m in ("linear", "nonlinear")}
        assert all(r.status == "ok" for r in runs.values())
        d = 1e3 * np.abs(runs["nonlinear"].gap - runs["linear"].gap).max()
        assert d == pytest.approx(d_mm, rel=3e-2)
    runs = {m: cosim_scaled(["guideway.deflection_ratio=500"], 1.0, m)[1]
            for m in ("linear", "nonlinear")}
    assert all(r.status == "failed" for r in runs.values())
    assert "touched the rail" in runs["linear"].message
    assert "beyond twice the nominal gap" in runs["nonlinear"].message
    assert runs["nonlinear"].time[-1] < runs["linear"].time[-1] - 0.3   # 5.236 / 5.692 s
