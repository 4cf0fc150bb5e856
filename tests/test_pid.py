"""The PID levitation controller (maglev.control.pid, PIDControllerComponent) and the stability
margins (maglev.control.margins): the law against its written form, stability and margins on every
load case, the margins against an independent eigenvalue and frequency-response check."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from maglev import config, scenario
from maglev.control import margins
from maglev.components import PIDControllerComponent
from maglev.control.lqg import LQGWeights, design_lqg, lqg_as_linear
from maglev.errors import ConfigError, ParameterError
from maglev.parameters import LOAD_CASES, OperatingPoint, VehicleParams
from maglev.control.pid import PIDGains, pid_law

#: documented floor of the default PID's margins over the three load cases (docs/controllers.md)
GRM_MIN_DB, PM_MIN_DEG = 3.5, 15.0


def test_law_is_the_written_pid():
    """pid_law's matrices against the law written out per magnet (module docstring)."""
    g = PIDGains(kp=1800.0, kd=30.0, ki=900.0, kc=250.0, tau_a=0.02)
    car = VehicleParams.for_load("full")
    R = car.R
    law = pid_law(g, car)
    rng = np.random.default_rng(3)
    for _ in range(5):
        xc = rng.normal(size=6)
        y = rng.normal(size=9)
        eta, dv = xc[:3], xc[3:]
        dz, dzd, di = y[:3], y[3:6], y[6:]
        di_ref = g.kp * dz + g.kd * dzd + g.ki * eta
        u = R * di_ref + g.kc * (di_ref - di)
        want = np.concatenate([dz, (u - dv) / g.tau_a])
        np.testing.assert_allclose(law.Ac @ xc + law.Bc @ y, want, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(law.Cc @ xc + law.Dc @ y, dv)


def test_component_integrates_the_law():
    """The component drives a coil (the vehicle's current equation) under a prescribed gap
    motion, its inputs set every 0.1 ms from solve_ivp of law + coil (rtol 1e-10). It takes
    the gap along its rate and the current along the coil equation's rate, which this
    current obeys: the inputs over a step are then O(h^2) off, the state O(h^2) = 1e-8
    relative after 10^4 steps; 1e-6 of the peak voltage is the tolerance (a held current,
    or a current that does not obey the coil equation, is O(h): 2e-3 here)."""
    g = PIDGains()
    car = VehicleParams()
    op = OperatingPoint.of(car)
    law = pid_law(g, car)
    c = PIDControllerComponent()
    w = np.array([5.0, 7.0, 9.0])
    gi = op.i0 / op.z0

    def gap(t):
        return 1e-3 * np.sin(w * t), 1e-3 * w * np.cos(w * t)

    def rhs(t, x):
        dz, dzd = gap(t)
        xc, di = x[:6], x[6:]
        return np.concatenate([law.Ac @ xc + law.Bc @ np.concatenate([dz, dzd, di]),
                               (xc[3:] - op.R * di) / op.L0 + gi * dzd])
    sol = solve_ivp(rhs, (0, 1), np.zeros(9), rtol=1e-10, atol=1e-13, dense_output=True)

    def inputs(t):
        dz, dzd = gap(t)
        return np.concatenate([op.z0 + dz, dzd, op.i0 + sol.sol(t)[6:]])
    h = 1e-4
    for k in range(10000):
        c.set_inputs(inputs(k * h))
        c.do_step(k * h, h)
    c.set_inputs(inputs(1.0))
    x = sol.sol(1.0)
    v = c.output_vector()
    peak = np.abs(x[3:6]).max()
    assert peak > 10.0
    np.testing.assert_allclose(v[:3] - op.v0, x[3:6], atol=1e-6 * peak)
    # the rate (u - dv) / tau_a is a difference of near-equal terms over tau_a: the state's
    # error shows 10x larger in it (measured 6e-6 of its peak)
    rate = rhs(1.0, x)[3:6]
    np.testing.assert_allclose(v[3:], rate, atol=2e-5 * np.abs(rate).max())


@pytest.mark.parametrize("load", list(LOAD_CASES))
def test_default_gains_hold_every_load_with_the_documented_margins(load):
    car = VehicleParams.for_load(load)
    law = pid_law(PIDGains(), car)
    assert margins.is_stable(car, law)
    m = margins.stability_margins(car, law)
    assert m["gain_reduction_margin_db"] >= GRM_MIN_DB
    assert m["phase_margin_deg"] >= PM_MIN_DEG
    assert m["gain_margin_db"] is None          # no phase crossover above the nominal gain


def _edges(car, ctrl, j):
    """(k_lo, k_hi) of magnet j's loop gain by bisection on the closed-loop eigenvalues,
    independent of python-control; k_hi = inf if 1e4 is still stable."""
    def stable(k):
        g = [1.0, 1.0, 1.0]
        g[j] = k
        return margins.is_stable(car, ctrl, g)

    def edge(b):
        a = 1.0
        if stable(b):
            return math.inf if b > 1 else 0.0
        for _ in range(60):
            m = math.sqrt(a * b)
            a, b = (m, b) if stable(m) else (a, m)
        return a
    return edge(1e-4), edge(1e4)


@pytest.mark.parametrize("kind", ["pid", "paper"])
def test_margins_match_eigenvalues_and_the_loop_response(kind):
    """python-control's crossings against (a) the loop gains at which a closed-loop pole
    crosses the imaginary axis, by bisection on the eigenvalues (the margins are those
    gains: rel 1e-3, python-control interpolates the crossing between grid points), and
    (b) L_j(j w) evaluated by a linear solve at the reported gain crossover: |L| = 1 and the
    phase margin is its angle from -180 deg (1e-3 and 0.1 deg, the interpolation again)."""
    car = VehicleParams()
    ctrl = (pid_law(PIDGains(), car) if kind == "pid"
            else lqg_as_linear(design_lqg(car, LQGWeights.preset("paper"))))
    for j in range(3):
        m = margins.loop_margins(car, ctrl, j)
        lo, hi = _edges(car, ctrl, j)
        assert m["k_lo"] == pytest.approx(lo, rel=1e-3)
        if math.isinf(hi):
            assert math.isinf(m["k_hi"])
        else:
            assert m["k_hi"] == pytest.approx(hi, rel=1e-3)
        A, B, C = margins.open_loop(car, ctrl, j)
        w = m["gain_crossover_rad_s"]
        L = -(C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B))[0, 0]
        assert abs(L) == pytest.approx(1.0, abs=1e-3)
        pm = 180.0 - abs(math.degrees(np.angle(L)))
        assert pm == pytest.approx(m["phase_margin_deg"], abs=0.1)
    # the LQG has a finite upper gain margin, which the summary reports
    s = margins.stability_margins(car, ctrl)
    if kind == "paper":
        assert 3.0 < s["gain_margin_db"] < 8.0 and s["gain_reduction_margin_db"] > 1.0


def test_unstable_loop_and_foreign_controller_have_no_margins():
    car = VehicleParams()
    weak = pid_law(PIDGains(kp=1000.0), car)          # kp < i0/z0: the magnet wins
    assert not margins.is_stable(car, weak)
    assert margins.stability_margins(car, weak) == {
        "gain_margin_db": None, "gain_reduction_margin_db": None, "phase_margin_deg": None}
    assert margins.stability_margins(car, None) is None


def test_controller_kind_and_gains_from_the_configuration(tmp_path):
    sc = scenario.build(config.load(None, ['controller.kind="pid"',
                                           "controller.parameters.kp=1900"]))
    assert sc.controller_kind == "pid" and sc.controller_settings.kp == 1900.0
    assert sc.controller_settings.kd == PIDGains().kd
    with pytest.raises(ConfigError, match="controller.parameters.kq"):
        scenario.build(config.load(None, ['controller.kind="pid"', "controller.parameters.kq=1"]))
    with pytest.raises(ParameterError, match="controller.parameters.tau_a"):
        scenario.build(config.load(None, ['controller.kind="pid"',
                                          "controller.parameters.tau_a=0"]))
    with pytest.raises(ConfigError, match="controller.kind"):
        scenario.build(config.load(None, ['controller.kind="fuzzy"']))
    with pytest.raises(ConfigError, match="LQG takes"):
        scenario.build(config.load(None, ["controller.parameters.kp=1"]))
    # a path in a TOML file is relative to the file
    fmu = tmp_path / "x.fmu"
    fmu.write_bytes(b"")
    toml = tmp_path / "c.toml"
    toml.write_text('[controller]\nkind = "x.fmu"\n')
    sc = scenario.build(config.load(toml))
    assert sc.controller_kind == "fmu" and sc.config["controller"]["kind"] == str(fmu)
    assert sc.controller_law() is None
