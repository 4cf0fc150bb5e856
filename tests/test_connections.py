"""The connections as data (orchestrator/cosim/connections.py): the SSP export writes the list, the
system's port groups and the master's positions are built from the same table, and changing
the table is the one place a connection is defined; a foreign controller that declares only
some of the contract is connected as it declares."""

import pytest

from maglev import config, scenario
from orchestrator.cosim import connections as cn
from orchestrator.fmu.ssp import NS, build_ssd
from orchestrator.cosim.system import CosimSystem

TWO_CARS = ["guideway.girders=1", "guideway.lead_in_m=10", "guideway.lead_out_m=2",
            "train.cars=2"]
FILES = {"guideway": "g.fmu", "vehicle": "v.fmu", "controller": "c.fmu", "pid": "p.fmu"}


@pytest.fixture(scope="module")
def sc():
    return scenario.build(config.load(None, TWO_CARS))


def _ssp_links(sc):
    system = build_ssd(sc, FILES).getroot().find(f"{{{NS['ssd']}}}System")
    return [(e.get("startElement"), e.get("startConnector"), e.get("endElement"),
             e.get("endConnector")) for e in system.find(f"{{{NS['ssd']}}}Connections")]


def _layouts(system):
    """instance name -> (its input layout, its output layout)."""
    L = system.layouts
    out = {"guideway": (L["gw_in"], L["gw_out"])}
    for k in range(1, system.nc + 1):
        out[f"car{k}"] = (L["car_in"], L["car_out"])
        out[f"ctrl{k}"] = (L["ctrl_in"], L["ctrl_out"])
    return out


def _block_and_index(layout, name):
    """(block, position in it) of the variable ``name`` in ``layout``."""
    i = layout.names.index(name)
    for block, sl in layout.slices.items():
        if sl.start <= i < sl.stop:
            return block, i - sl.start
    raise AssertionError(name)


def _check_groups_carry(system):
    """Every connection of the system's list is a transfer of its port groups: the source
    variable is read in its instance's output group and the target set in its input group,
    in the same signal's block at the same magnet (guideway port m = 3 (k - 1) + j for car
    k's magnet j: the master copies the block of car k to the guideway's [3(k-1), 3k)); and
    the controller's inputs take exactly the car outputs the list names (ctrl_src)."""
    lay = _layouts(system)
    groups = {"guideway": (system.gw_in, system.gw_out)}
    for k in range(system.nc):
        groups[f"car{k + 1}"] = (system.car_in[k], system.car_out[k])
        groups[f"ctrl{k + 1}"] = (system.ctrl_in[k], system.ctrl_out[k])
    for c in system.connections:
        assert groups[c.from_instance][1].names == tuple(lay[c.from_instance][1].names)
        assert groups[c.to_instance][0].names == tuple(lay[c.to_instance][0].names)
        src_block, i = _block_and_index(lay[c.from_instance][1], c.from_variable)
        dst_block, j = _block_and_index(lay[c.to_instance][0], c.to_variable)
        assert src_block == dst_block, c
        k = int((c.to_instance if c.from_instance == "guideway" else c.from_instance)[-1]) - 1
        if c.from_instance == "guideway":
            i -= 3 * k
        if c.to_instance == "guideway":
            j -= 3 * k
        if not c.to_instance.startswith("ctrl"):    # a controller's inputs may be partial
            assert i == j, c
    src = {c.to_variable: c.from_variable for c in system.connections if c.to_instance == "ctrl1"}
    ctrl_in = system.ctrl_in[0].names
    assert sorted(ctrl_in) == sorted(src)
    car_names = system.car_out[0].names
    assert [car_names[i] for i in system.ctrl_src] == [src[n] for n in ctrl_in]


def test_ssp_list_and_port_groups_agree(sc):
    """The SSP's connections are the list (same entries, same order), the in-process system
    connects the same list, and its port groups carry every entry of it."""
    links = _ssp_links(sc)
    expected = [tuple(c) for c in cn.connections(sc.train.n_cars)]
    # per car and magnet: position, surface, its rate, gap, its rate, current, voltage, its
    # rate, force, its rate
    assert len(expected) == 10 * 3 * sc.train.n_cars == 60
    assert links == expected
    system = CosimSystem(sc)
    assert [tuple(c) for c in system.connections] == expected
    _check_groups_carry(system)


def test_the_table_is_the_one_place_a_connection_is_defined(sc, monkeypatch):
    """Drop the force-rate row from the table: the SSP export loses its 6 connections and
    the guideway's and cars' transfer vectors lose those ports; nothing else needs a change."""
    rows = [s for s in cn.SIGNALS if s.name != "force_rate"]
    assert len(rows) == len(cn.SIGNALS) - 1
    monkeypatch.setattr(cn, "SIGNALS", tuple(rows))
    links = _ssp_links(sc)
    assert len(links) == 9 * 3 * sc.train.n_cars
    assert links == [tuple(c) for c in cn.connections(sc.train.n_cars)]
    assert not any(c[1].startswith("force_rate") for c in links)
    gw_in = cn.layout(cn.GUIDEWAY, "in", n_magnets=6)
    car_out = cn.layout(cn.CAR, "out")
    assert "force_rate" not in gw_in and "force_rate" not in car_out
    assert gw_in.names == [f"{p}_{m}" for p in ("position", "force") for m in range(1, 7)]


def test_a_controller_with_part_of_the_contract(fmus, faulty_fmu, sc):
    """The faulty controller FMU declares the gaps only and no voltage rates: the system
    connects its three gap inputs and its voltages and nothing else, and its port groups
    carry that list."""
    system = CosimSystem(sc, fmus, controller_fmu=faulty_fmu,
                         controller_parameters={"fault": 0})
    try:
        assert not system.has_vrate
        assert system.ctrl_inputs == ["airgap_1", "airgap_2", "airgap_3"]
        assert list(system.ctrl_out[0].names) == ["voltage_1", "voltage_2", "voltage_3"]
        to_ctrl = {(c.from_variable, c.to_variable) for c in system.connections
                   if c.to_instance.startswith("ctrl")}
        assert to_ctrl == {(f"airgap_{j}", f"airgap_{j}") for j in (1, 2, 3)}
        from_ctrl = {c.from_variable for c in system.connections
                     if c.from_instance.startswith("ctrl")}
        assert from_ctrl == {"voltage_1", "voltage_2", "voltage_3"}
        # per magnet 5 connections between the guideway and the car, 1 gap, 1 voltage
        assert len(system.connections) == 7 * 3 * sc.train.n_cars
        _check_groups_carry(system)
        assert any("airgap_rate_1" in n and "not connected" in n for n in system.notes)
    finally:
        system.terminate()


def test_controller_ports_keeps_a_rate_only_whole():
    """``controller_ports``: each contract input on its own, the voltage rates only all three
    (a controller with voltage_rate_1 alone is held, as one without any)."""
    ins, outs = cn.controller_ports(["current_2", "airgap_1", "foo"],
                                    ["voltage_1", "voltage_2", "voltage_3", "voltage_rate_1"])
    assert ins == ["airgap_1", "current_2"]
    assert outs == ["voltage_1", "voltage_2", "voltage_3"]
    _, outs = cn.controller_ports([], [f"{p}_{j}" for p in ("voltage", "voltage_rate")
                                       for j in (1, 2, 3)])
    assert outs == cn.CONTRACT_OUTPUTS + [f"voltage_rate_{j}" for j in (1, 2, 3)]
