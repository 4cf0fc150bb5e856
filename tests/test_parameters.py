"""Table 1 parameters, the magnet operating point (docs/model.md §3) and Table 2 presets."""

import numpy as np
import pytest

from maglev.constants import G, MU0
from maglev.errors import ParameterError
from maglev.parameters import (TABLE2, GirderParams, LOAD_CASES, OperatingPoint, TrainParams,
                               VehicleParams, girder_EI, table2_mass_per_length)


def magnet_force(i, z, car):
    """Paper Eq. (1): F = mu0 A (N i / (2 z))^2, written independently of the package."""
    return MU0 * car.A * (car.N * i / (2.0 * z)) ** 2


@pytest.mark.parametrize("load", list(LOAD_CASES))
def test_operating_point_balances_the_static_load(load):
    car = VehicleParams.for_load(load)
    op = OperatingPoint.of(car)
    static = car.m_c * G / 3 + car.m_b * G          # a_2 = 0, a_1 = -a_3: equal shares
    # the nominal current must carry exactly the static load (round-off only)
    assert op.F0 == pytest.approx(np.full(3, static), rel=1e-12)
    assert magnet_force(op.i0, car.z0, car) == pytest.approx(op.F0, rel=1e-12)
    # k_i and k_z are the partial derivatives of Eq. (1) at the operating point; a central
    # difference with a 1e-6 relative step is accurate to ~1e-10
    di, dz = 1e-6 * op.i0[0], 1e-6 * car.z0
    ki = (magnet_force(op.i0 + di, car.z0, car) - magnet_force(op.i0 - di, car.z0, car)) / (2 * di)
    kz = -(magnet_force(op.i0, car.z0 + dz, car) - magnet_force(op.i0, car.z0 - dz, car)) / (2 * dz)
    assert op.k_i == pytest.approx(ki, rel=1e-8)
    assert op.k_z == pytest.approx(kz, rel=1e-8)
    # inductance of the magnetic circuit L = mu0 N^2 A / (2 z0)
    assert op.L0 == pytest.approx(MU0 * car.N ** 2 * car.A / (2 * car.z0), rel=1e-12)


def test_normal_load_figures_of_the_model_page():
    op = OperatingPoint.of(VehicleParams.for_load("normal"))
    assert op.i0[0] == pytest.approx(13.6, abs=0.05)      # docs/model.md §3: 13.6 A
    assert op.L0 == pytest.approx(8.76, abs=0.005)        # 8.76 H
    assert op.F0[0] == pytest.approx(81.1e3, rel=1e-3)    # 81.1 kN


def test_table1_literal_current_would_not_balance():
    """The inconsistency docs/model.md §3 resolves: i0 = 20 A gives 175.2 kN, not the static load."""
    car = VehicleParams.for_load("normal")
    assert magnet_force(20.0, car.z0, car) == pytest.approx(175.2e3, rel=1e-3)


@pytest.mark.parametrize("L,dr,m,f1", TABLE2)
def test_table2_mass_interpolation_reproduces_rows(L, dr, m, f1):
    assert table2_mass_per_length(L, dr) == pytest.approx(m, rel=1e-12)


def test_mass_interpolation_between_rows():
    # separable interpolation: m(30, 2000) = m(30, 1500) m(25, 2000) / m(25, 1500)
    assert table2_mass_per_length(30.0, 2000.0) == pytest.approx(3090 * 3040 / 2840, rel=1e-12)
    assert table2_mass_per_length(27.5, 1500.0) == pytest.approx(0.5 * (2840 + 3090), rel=1e-12)


def test_ei_from_deflection_ratio():
    EI = girder_EI(25.0, 1500.0)
    delta = 359e3 * 25.0 ** 3 / (48 * EI)
    assert 25.0 / delta == pytest.approx(1500.0, rel=1e-12)


def test_train_geometry():
    tr = TrainParams()
    off = tr.magnet_offsets()
    np.testing.assert_allclose(off, [3.6, 0, -3.6, -9.9, -13.5, -17.1])
    assert tr.length_m == pytest.approx(20.7)


@pytest.mark.parametrize("field,value", [("m_c", -1.0), ("m_b", -3100.0), ("k_s", 0.0), ("R", -1.0),
                                         ("z0", 0.0), ("I_c", float("nan"))])
def test_bad_vehicle_values_name_the_parameter(field, value):
    with pytest.raises(ParameterError, match=f"vehicle.{field}"):
        VehicleParams(**{field: value})


def test_bad_girder_and_train_values():
    with pytest.raises(ParameterError, match="spans_per_girder"):
        GirderParams(n_spans=4)
    with pytest.raises(ParameterError, match="mass_per_length"):
        GirderParams(mass_per_length=-5.0)
    with pytest.raises(ParameterError, match="speed_kmh"):
        TrainParams(speed=0.0)
    with pytest.raises(ParameterError, match="speed_kmh"):
        TrainParams(speed=501 / 3.6)
    with pytest.raises(ParameterError, match="train.load"):
        VehicleParams.for_load("heavy")
