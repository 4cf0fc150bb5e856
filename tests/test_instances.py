"""The two kinds of instance a master steps (orchestrator.cosim.instances) behave the same on a
closed gap, and the gap failures carry their kind as a type (maglev.errors.gap_error)."""

import numpy as np

from maglev.components.vehicle import VehicleComponent
from maglev.errors import GapClosedError, GapError, GapOpenedError, SimulationError, gap_error
from orchestrator.cosim.instances import ComponentInstance, FMUInstance


def test_gap_error_carries_the_kind_and_builds_the_message():
    closed = gap_error(2, 1.234, 102.0, -0.01, car=1)
    assert type(closed) is GapClosedError and isinstance(closed, (GapError, SimulationError))
    assert str(closed) == ("car 1 magnet 2 touched the rail at t = 1.2340 s, x = 102.00 m "
                           "(gap fluctuation -10.00 mm)")
    opened = gap_error(3, 6.201, 84.51, 0.01006)
    assert type(opened) is GapOpenedError
    assert str(opened) == ("magnet 3 opened beyond twice the nominal gap at t = 6.2010 s, "
                           "x = 84.51 m (gap fluctuation 10.06 mm)")


def test_in_process_and_fmu_instances_agree_on_a_closed_gap(fmus):
    """The surface 20 mm up under magnet 1, twice the 10 mm nominal gap: the gap closes in the
    first step. Both instances take the step and the next (the model keeps going, the master's
    gap check decides; the FMU logs a warning) and give the same outputs bit for bit (the same
    component behind both, so exactly equal)."""
    comp = ComponentInstance(VehicleComponent(), "car1")
    fmu = FMUInstance(fmus["vehicle"], "car1")
    try:
        got = {}
        for inst in (comp, fmu):
            surface = inst.port_group(["surface_1"])
            out = inst.port_group(["airgap_1", "force_1", "heave"])
            rows = []
            for k in range(2):
                surface.set([0.02])
                inst.do_step(k * 1e-3, 1e-3)          # raises StepError on a failed step
                rows.append(out.get())
            got[inst] = np.array(rows)
        assert np.array_equal(got[comp], got[fmu])
        assert got[comp][0, 0] < 0.0                  # the gap is closed
        c = comp.comp
        assert c.status == "gap_closed"
        assert c.message.startswith("magnet 1 touched the rail at t = 0.0010 s")
        assert "magnet 1 touched the rail" in fmu.last_log         # the FMU's warning
    finally:
        fmu.terminate()


def test_read_is_get_without_the_check_and_check_values_names_the_first_bad_row():
    """``PortGroup.read`` gives what ``get`` gives, without its finiteness check; one
    ``check_values`` over the rows of several groups raises the StepError ``get`` would, for
    the first group whose row holds a NaN, an inf or a value beyond VALUE_MAX, naming its
    instance and variable."""
    import pytest
    from orchestrator.cosim.instances import VALUE_MAX, StepError, check_values
    insts = [ComponentInstance(VehicleComponent(), f"car{k + 1}") for k in range(2)]
    groups = [i.port_group(["airgap_1", "current_2"]) for i in insts]
    assert np.array_equal(groups[0].read(), groups[0].get())
    rows = np.array([g.read() for g in groups])
    check_values(groups, rows)                      # all usable: nothing
    for bad in (np.nan, np.inf, 2 * VALUE_MAX):
        r = rows.copy()
        r[1, 1] = bad
        with pytest.raises(StepError, match="car2.*current_2"):
            check_values(groups, r)
