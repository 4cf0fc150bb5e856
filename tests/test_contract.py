"""The master-execution contract (docs/orchestrator.md, "The contract of a master"): the
counters and ``release()`` declared on ``Master``, one stats dict in the result, each method's
options checked, and the ``state()`` / ``restore()`` pair that the rollback and the stability
analysis share. In-process components, a short line: seconds."""

import numpy as np
import pytest

from maglev import config, scenario
from orchestrator.cosim.master import ALGORITHMS, Master, make_master
from orchestrator.cosim.system import CosimSystem

SHORT = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2", "train.cars=1"]


@pytest.fixture(scope="module")
def sc():
    return scenario.build(config.load(None, SHORT))


@pytest.mark.parametrize("method", sorted(ALGORITHMS))
def test_every_method_has_every_counter_and_one_stats_dict(method, sc):
    """Every counter of ``Master.COUNTERS`` is an attribute of every method from the start (0),
    and the run's ``info`` holds :meth:`stats`, key for key, with the values at the end."""
    m = make_master(method, CosimSystem(sc, None), None)
    assert all(getattr(m, a) == 0 for a in Master.COUNTERS)
    res = m.run(0.05)
    st = m.stats()
    assert set(st) == set(Master.COUNTERS.values()) | set(Master.FIGURES.values()) | {"fmu_calls"}
    assert {k: res.info[k] for k in st} == st
    assert st["n_steps"] == m.n_steps > 0 and st["fmu_calls"] > st["n_steps"]
    m.release()                             # declared on every method; twice is harmless


@pytest.mark.parametrize("method", ["gauss-seidel", "multirate", "loop"])
def test_state_and_restore_repeat_the_following_steps_bit_for_bit(method, sc):
    """The master's state (``state()``) with the instances' (``get_state``), set back after five
    steps, gives the same five steps again, compared with == (no tolerance); the views of the
    store (``pos``, ``F``, the signal store's arrays) stay the arrays they were."""
    system = CosimSystem(sc, None)
    m = make_master(method, system, 0.004, **({"min_step": 0.004, "max_step": 0.004}
                                              if ALGORITHMS[method].variable_step else {}))
    m.initialize()
    for _ in range(3):
        m.step()
    saved = ([i.get_state() for i in system.instances], m.state())
    views = (m.position, m.force, m.signals.airgap)

    def five():
        for _ in range(5):
            m.step()
        return np.concatenate([np.ravel(v) for k, v in m.state().items() if k != "k"
                               for v in (v if isinstance(v, list) else [v])])

    first = five()
    for inst, s in zip(system.instances, saved[0]):
        inst.set_state(s)
    m.restore(saved[1])
    assert m.k == 3
    again = five()
    assert np.array_equal(first, again)
    assert views[0] is m.position and views[1] is m.force and views[2] is m.signals.airgap
    assert np.shares_memory(m.position, m._gw_u) and np.shares_memory(m.force, m._gw_u)


def test_fixed_entries_are_the_positions(sc):
    """``state_fixed`` names the magnets' positions in the guideway's inputs (what moves at the
    train speed whatever the coupling), nothing else."""
    m = make_master("gauss-seidel", CosimSystem(sc, None), 0.004)
    m.initialize()
    fixed = m.state_fixed()
    assert set(fixed) == {"_gw_u"}
    got = m._gw_u[fixed["_gw_u"]]
    assert np.array_equal(got, m.position)


def test_gap_check_is_an_option(sc):
    """``gap_check=False`` (the stability analysis' linear model) turns the master's check off;
    by default a gap out of (0, 2 z_0) raises."""
    from maglev.errors import GapError
    m = make_master("jacobi", CosimSystem(sc, None), 0.001)
    m.initialize()
    m.airgap[0] = 0.0
    with pytest.raises(GapError):
        m.check_gaps(0.0)
    m2 = make_master("jacobi", CosimSystem(sc, None), 0.001, gap_check=False)
    m2.initialize()
    m2.airgap[0] = 0.0
    m2.check_gaps(0.0)


def test_placed_scenario_moves_the_train_only(sc):
    """``Scenario.placed`` centres the magnets on a point at t = 0 (the car-guideway loop's
    train), a copy: the original keeps its lead-in."""
    p = sc.placed(5.0)
    pos = p.positions(0.0)
    assert 0.5 * (pos.min() + pos.max()) == pytest.approx(5.0, abs=1e-12)
    assert sc.x_front0 == -sc.lead_in_m and p.lead_in_m == sc.lead_in_m


def test_one_name_per_signal(sc):
    """A signal has its port's name (connections.SIGNALS and OBSERVED) in the master, the
    signal store, the recorder, the RunResult and the CSV columns; ``gap`` and ``gap_rate``
    are read-only aliases of the result's ``airgap`` and ``airgap_rate``."""
    import re

    from orchestrator.cosim import connections as cn
    from orchestrator.cosim.recorder import Recorder

    observed = [blk for role in cn.OBSERVED.values() for blk in role]
    ports = ({s.name for s in cn.SIGNALS} | {name for name, _ in observed}
             | {p.split("_{")[0] for _, pats in observed for p in pats})
    m = make_master("gauss-seidel", CosimSystem(sc, None), 0.004)
    res = m.run(0.02)
    assert all(hasattr(m, p) for p in ports - {"motion"})
    assert set(vars(m.signals)) - {"z0", "i0", "v0"} <= ports
    assert set(Recorder(m.signals, 2, 1).shapes()) - {"time", "x_front"} <= ports
    signals = {k for k, v in vars(res).items() if isinstance(v, np.ndarray)}
    assert signals - {"time", "x_front", "energy"} <= ports
    assert res.gap is res.airgap and res.gap_rate is res.airgap_rate
    with pytest.raises(AttributeError):
        res.gap = res.airgap
    matched = 0
    for name, _ in res.columns():
        got = re.fullmatch(r"car\d+_([a-z_]+?)(_\d)?_(mm|mm_s|A|V|kN|mrad|m_s2|rad_s2)", name)
        if got:
            assert got.group(1) in ports, name
            matched += 1
    assert matched == 4 + 5 * 3                 # one car: its motion, five signals per magnet
