"""The ``loop`` method (the default of ``run``): each car's levitation loop solved at the step's
end through probed interface Jacobians with Hermite-consistent slopes.

What is checked: the probed sensitivities against finite differences of the components
themselves; the interface consistent to rounding for linear FMUs (the method's exactness up
to the input shape); its order and accuracy against the monolithic reference; a controller
FMU without state support; the nonlinear magnet at the defaults; every method with either
magnet."""

import numpy as np
import pytest

from maglev import config, scenario
from maglev.components import ControllerComponent, VehicleComponent
from maglev.metrics import max_gap
from maglev.reference import solve_reference
from orchestrator.cosim.master import ALGORITHMS, LoopCoupled, make_master
from orchestrator.cosim.run import cosimulate
from orchestrator.cosim.system import CosimSystem

SHORT = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2", "train.cars=1"]


def _fixed(sets, h):
    """The loop method held at step ``h`` (min = max), without the loop pilot."""
    return list(sets) + ["cosim.method=loop", f"cosim.min_step_s={h}", f"cosim.max_step_s={h}",
                         "cosim.loop_rtol=0"]


def test_probed_jacobians_equal_finite_differences_of_the_components():
    """J (car gap, gap rate, current per voltage slope) and K (controller voltage, voltage rate
    per gap slope) as the master probes them through the instances equal central differences
    of the components themselves from the same state (1e-6 relative: both are exact for a
    linear model, the difference is rounding), and F (the controller's feedthrough) equals the
    differences of its outputs in its inputs."""
    sc = scenario.build(config.load(None, SHORT))
    system = CosimSystem(sc, None)
    m = make_master("loop", system, 0.004, min_step=0.004, max_step=0.004)
    m.initialize()
    for k in range(5):
        m.try_step(0.004 * k, 0.004, force=True)
    J, K, F = m.jacobians(0, 0.004)
    car, ctrl = system.cars[0].comp, system.ctrls[0].comp
    # the car: advance from one state with voltage slopes +-d, read gap, gap rate, current
    s0 = car.get_state()
    h, d = 0.004, 10.0
    names = VehicleComponent.output_names()
    rows = [names.index(f"{q}_{j}") for q in ("airgap", "airgap_rate", "current") for j in (1, 2, 3)]
    col = VehicleComponent.input_names()
    Jfd = np.zeros((9, 3))
    for j in range(3):
        out = []
        for sgn in (1, -1):
            car.set_state(s0)
            u = car.u.copy()            # every input at once, at the car's time (as the master)
            u[col.index(f"voltage_rate_{j + 1}")] += sgn * d
            car.set_inputs(u)
            car.do_step(car.t, h)
            out.append(car.output_vector()[rows])
        Jfd[:, j] = (out[0] - out[1]) / (2 * d)
    car.set_state(s0)
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-6 * np.abs(Jfd).max())
    # the controller: gap slope +-d, read voltages and their rates at the same end inputs
    c0 = ctrl.get_state()
    cin = ControllerComponent.input_names()
    start = ctrl.u.copy()
    end = start.copy()
    Kfd = np.zeros((6, 3))
    dg = 1e-3
    for j in range(3):
        out = []
        for sgn in (1, -1):
            ctrl.set_state(c0)
            u = start.copy()
            u[cin.index(f"airgap_rate_{j + 1}")] += sgn * dg
            ctrl.set_inputs(u)
            ctrl.do_step(ctrl.t, h)
            ctrl.set_inputs(end)
            out.append(ctrl.output_vector().copy())
        Kfd[:, j] = (out[0] - out[1]) / (2 * dg)
    ctrl.set_state(c0)
    np.testing.assert_allclose(K, Kfd, rtol=1e-6, atol=1e-6 * np.abs(Kfd).max())
    # the feedthrough: outputs per input (gap, gap rate, current), no step
    Ffd = np.zeros((6, 9))
    base = ctrl.u.copy()
    for i, (q, dq) in enumerate((("airgap", 1e-5), ("airgap_rate", 1e-3), ("current", 1e-2))):
        for j in range(3):
            u = base.copy()
            u[cin.index(f"{q}_{j + 1}")] += dq
            ctrl.set_inputs(u)
            hi = ctrl.output_vector().copy()
            u[cin.index(f"{q}_{j + 1}")] -= 2 * dq
            ctrl.set_inputs(u)
            Ffd[:, 3 * i + j] = (hi - ctrl.output_vector()) / (2 * dq)
    ctrl.set_inputs(base)
    np.testing.assert_allclose(F, Ffd, rtol=1e-6, atol=1e-6 * np.abs(Ffd).max())
    system.terminate()


def test_the_loop_interface_is_consistent_to_rounding_for_linear_fmus(fmus, monkeypatch):
    """With the linear magnet and the LQG (FMUs), the solved slopes are the Hermite-consistent
    slopes of the values the FMUs reach, to rounding: the largest residual after a car's
    re-step (evaluated here, CHECK_EXACT_LOOP; a run leaves it out for a linear car and
    controller) is below 1e-6 of the tolerance's scale (the method is exact up to the input
    shape), and no re-step beyond the first was needed; the run without the evaluation is
    the same, == ."""
    sc = scenario.build(config.load(None, SHORT))
    plain, m0, _ = cosimulate(sc, fmus=fmus)
    assert m0._loop_exact and m0.max_loop_residual == 0.0
    monkeypatch.setattr(LoopCoupled, "CHECK_EXACT_LOOP", True)
    res, m, _ = cosimulate(sc, fmus=fmus)
    assert res.status == "ok", res.message
    assert m.name == "loop" and m.n_steps > 100
    assert 0.0 < m.max_loop_residual < 1e-6
    assert m.n_loop_iterations == 0
    assert np.array_equal(res.gap, plain.gap) and np.array_equal(res.voltage, plain.voltage)


def test_order_and_error_against_the_reference():
    """One car on rigid track at 110 km/h, the loop method held at 8, 4, 2 ms (in process):
    the max-gap error against the monolithic reference falls at least 4x per halving (order
    >= 2; measured about 8x, order 3) and is below 0.1 % at 4 ms (gauss-seidel's is 0.7 % on
    the baseline there)."""
    base = ["guideway.rigid=true", "train.cars=1"]
    sc = scenario.build(config.load(None, base))
    ref = max_gap(sc, solve_reference(sc))
    err = []
    for h in (0.008, 0.004, 0.002):
        s = scenario.build(config.load(None, _fixed(base, h)))
        res, m, _ = cosimulate(s, in_process=True)
        assert res.status == "ok", res.message
        err.append(abs(max_gap(s, res) / ref - 1))
    assert err[0] / err[1] > 4 and err[1] / err[2] > 4, err
    assert err[1] < 1e-3, err


@pytest.fixture(scope="module")
def stateless_pd(tmp_path_factory):
    """The foreign PD controller FMU without state support (pythonfmu's default:
    canGetAndSetFMUstate = false)."""
    from pathlib import Path

    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "foreign" / "pd_controller_fmu.py"
    out = tmp_path_factory.mktemp("stateless")
    return Path(FmuBuilder.build_FMU(script, dest=out / "PDController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=False))


def test_a_controller_without_state_support_runs_at_the_defaults(fmus, stateless_pd):
    """A controller FMU that cannot save its state: the loop method steps it once per step and
    rolls nothing back (no rejected step, no controller state saved), and the run matches the
    monolithic reference of the same law within the acceptance bound (0.5 %); the controlled
    method refuses it."""
    from orchestrator.cosim.instances import FMUInstance
    from test_run_cli import pd_law
    assert not FMUInstance(stateless_pd, "probe").can_get_and_set_state
    sc = scenario.build(config.load(None, SHORT))
    ref = solve_reference(sc, pd_law())
    res, m, system = cosimulate(sc, fmus=fmus, controller_fmu=stateless_pd)
    assert res.status == "ok", res.message
    assert not m.ctrl_stateful and m.n_rejected == 0
    # the car alone is saved (for its re-steps): a step that cannot be rolled back needs no
    # guideway state
    assert m.n_state_saves == m.n_steps
    assert abs(max_gap(sc, res) / max_gap(sc, ref) - 1) < 0.005
    from maglev.errors import ParameterError
    with pytest.raises(ParameterError, match="canGetAndSetFMUstate = false"):
        cosimulate(sc, fmus=fmus, controller_fmu=stateless_pd, method="controlled")


def test_nonlinear_magnet_at_the_defaults(fmus, reference_cache):
    """``vehicle.magnet = "nonlinear"`` at the defaults of run (FMUs): the loop's slopes are
    solved with the Jacobians of the first step (quasi-Newton) and the run matches the
    nonlinear reference within 0.5 % (max gap); the residual left is within the loop's own
    tolerance (LOOP_TOL of the estimate's scale)."""
    sets = SHORT + ["vehicle.magnet=nonlinear"]
    sc, ref = reference_cache(*sets)
    res, m, _ = cosimulate(sc, fmus=fmus)
    assert res.status == "ok", res.message
    assert abs(max_gap(sc, res) / max_gap(sc, ref) - 1) < 0.005
    assert m.max_loop_residual <= LoopCoupled.LOOP_TOL * 1.000001 or m.n_loop_iterations > 0


@pytest.mark.parametrize("magnet", ["linear", "nonlinear"])
@pytest.mark.parametrize("method", list(ALGORITHMS))
def test_every_method_runs_either_magnet(method, magnet):
    """Every master algorithm with either magnet model runs the short case to its end (in
    process) and its max gap is within 3 % of the reference's (each at its default step: a
    coarse bound, the methods' own accuracy is tested elsewhere)."""
    sets = SHORT + [f"vehicle.magnet={magnet}"]
    sc = scenario.build(config.load(None, sets))
    ref = max_gap(sc, solve_reference(sc))
    res, m, _ = cosimulate(sc, in_process=True, method=method)
    assert res.status == "ok", res.message
    assert abs(max_gap(sc, res) / ref - 1) < 0.03


TWO = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2", "train.cars=2"]


def _loop_run(sets, linear=None, steps=40, h=0.004, rejects=(), calls=None, loop_tol=None):
    """The loop method held at ``h`` for ``steps`` steps (in process), the steps of
    ``rejects`` rolled back once first; ``linear`` overrides the system's ``ctrl_linear``;
    ``calls`` (a list) records each controller's calls; ``loop_tol`` the re-steps' stop
    test (``LoopCoupled.LOOP_TOL``). Returns the store's signals stacked
    per step and the master."""
    sc = scenario.build(config.load(None, sets))
    system = CosimSystem(sc, None)
    if linear is not None:
        system.ctrl_linear = linear
    if calls is not None:
        for inst, group in zip(system.ctrls, system.ctrl_in):
            _record(inst, group, calls)
    m = make_master("loop", system, h, min_step=h, max_step=h)
    if loop_tol is not None:
        m.LOOP_TOL = loop_tol
    m.initialize()
    rows = []
    for k in range(steps):
        if k in rejects:
            assert not m.try_step(k * h, h, reject=True).accepted
        assert m.try_step(k * h, h, force=True).accepted
        s = m.signals
        rows.append(np.concatenate([s.position, s.airgap, s.airgap_rate, s.current, s.voltage,
                                    s.force, s.midspan, s.motion.ravel()]))
    return np.array(rows), m


def _record(inst, group, calls):
    """Log (instance name, call) in ``calls`` for the steps, state restores and input sets of
    a controller instance (its inputs' port group ``group``)."""
    def wrap(f, what):
        def w(*a):
            calls.append((inst.name, what))
            return f(*a)
        return w
    inst.do_step = wrap(inst.do_step, "do_step")
    inst.set_state = wrap(inst.set_state, "set_state")
    group.set = wrap(group.set, "set")


def test_two_cars_roll_back_bit_for_bit():
    """Two cars (their loops one stacked solve): steps rejected and redone with the same size
    give bit for bit the run that never rejected them (== after 40 steps): a rejected step
    leaves the store as it found it (it is written only when a step is accepted) and every
    FMU is set back."""
    a, _ = _loop_run(TWO)
    b, m = _loop_run(TWO, rejects=(3, 11, 12, 30))
    assert m.n_rejected == 4
    assert np.array_equal(a, b)


@pytest.mark.parametrize("magnet", ["linear", "nonlinear"])
def test_linear_controller_outputs_equal_the_read(magnet):
    """A controller declared linear (the LQG) gives its end outputs after a re-step from its
    probed K and F instead of a set-and-read: the same run to rounding (1e-11 of each
    signal's peak; the two differ by the finite differences' rounding in K and F) with two
    FMI calls fewer per controller re-step, also with the nonlinear magnet's quasi-Newton
    re-steps (their stop test tightened, so that the cars re-step a different number of
    times)."""
    sets = TWO + [f"vehicle.magnet={magnet}"]
    tol = 1e-7 if magnet == "nonlinear" else None
    read, m_read = _loop_run(sets, linear=False, loop_tol=tol)
    lin, m_lin = _loop_run(sets, linear=True, loop_tol=tol)
    assert m_lin._ctrl_linear and not m_read._ctrl_linear
    peak = np.abs(read).max(axis=0)
    assert (np.abs(lin - read) <= 1e-11 * np.maximum(peak, 1e-300)).all()
    assert m_lin.n_loop_iterations == m_read.n_loop_iterations
    if magnet == "nonlinear":
        assert m_lin.n_loop_iterations > 0
    restep = m_lin.nc * (m_lin.n_steps + m_lin.n_rejected) + m_lin.n_loop_iterations
    calls = lambda m: sum(i.calls for i in m.sys.instances)     # noqa: E731
    assert calls(m_read) - calls(m_lin) == 2 * restep


def test_a_controller_steps_only_after_its_inputs_are_set():
    """FMI semantics with the end outputs computed (no set after a re-step): every step of a
    controller comes after a set of its inputs since its last step or state restore."""
    calls = []
    _loop_run(TWO, linear=True, steps=20, rejects=(5,), calls=calls)
    for name in ("ctrl1", "ctrl2"):
        seen = [c for n, c in calls if n == name]
        assert seen.count("do_step") > 20
        fresh = False
        for c in seen:
            if c == "set":
                fresh = True
            elif c == "do_step":
                assert fresh, seen
                fresh = False
            else:                               # a restored state: set again before a step
                fresh = False
