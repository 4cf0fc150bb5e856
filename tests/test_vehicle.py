"""The car model (docs/model.md §2) against the component equations written out independently."""

import numpy as np
import pytest

from maglev.parameters import VehicleParams
from maglev.vehicle import CarModel


@pytest.fixture(scope="module")
def car():
    return CarModel.of(VehicleParams.for_load("normal"))


def spec_rhs(p, op, x, dv, r, rd):
    """docs/model.md §2, equation by equation, without matrices."""
    zc, th, zb = x[0], x[1], x[2:5]
    zcd, thd, zbd = x[5], x[6], x[7:10]
    di = x[10:13]
    a = np.asarray(p.a)
    s = zc - a * th - zb
    sd = zcd - a * thd - zbd
    f = p.k_s * s + p.c_s * sd
    dz, dzd = zb - r, zbd - rd
    dF = op.k_i * di - op.k_z * dz
    out = np.empty(13)
    out[0:5] = x[5:10]
    out[5] = -f.sum() / p.m_c
    out[6] = (a * f).sum() / p.I_c
    out[7:10] = (f - dF) / p.m_b
    out[10:13] = (-op.R * di + op.L0 * (op.i0 / op.z0) * dzd + dv) / op.L0
    return out


def test_matrices_match_the_component_equations(car):
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=13) * np.r_[1e-3 * np.ones(5), 1e-2 * np.ones(5), np.ones(3)]
        dv, r, rd = rng.normal(size=3) * 10, rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2
        want = spec_rhs(car.params, car.op, x, dv, r, rd)
        got = car.derivative(x, dv, r, rd)
        # same arithmetic up to the order of summation: round-off only
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())


def test_energy_rates_balance_exactly(car):
    """d/dt (E_K + E_S) = dE_C + dE_M - dE_D at any state (paper Eq. 15 differentiated)."""
    rng = np.random.default_rng(1)
    p = car.params
    for _ in range(5):
        x = rng.normal(size=13) * 1e-3
        dv, r, rd = rng.normal(size=3), rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-3
        xd = car.derivative(x, dv, r, rd)
        s, sd = car.suspension_stretch(x)
        dEK = p.m_b * (x[7:10] * xd[7:10]).sum()
        dES = p.k_s * (s * sd).sum()
        _, _, dEC, dEM, dED = car.energy_rates(x, r)
        assert dEK + dES == pytest.approx(dEC + dEM - dED, rel=1e-9, abs=1e-15)


def test_open_loop_magnet_is_unstable_near_17_rad_s(car):
    ev = np.linalg.eigvals(car.A)
    unstable = ev[ev.real > 0]
    assert len(unstable) == 3                        # one per magnet
    # docs/model.md §6: "unstable open loop at about +17 rad/s (2.7 Hz)"
    assert np.all(np.abs(unstable.imag) < 1e-9)
    assert 15.0 < unstable.real.min() and unstable.real.max() < 19.0


def test_static_equilibrium_is_an_equilibrium(car):
    """Zero deviation, zero inputs: the state does not move (the weight is carried by F0)."""
    assert np.all(car.derivative(np.zeros(13), np.zeros(3), np.zeros(3), np.zeros(3)) == 0.0)


def test_uniform_track_offset_moves_the_car_rigidly(car):
    """A constant surface offset r with the currents compensating gives a new equilibrium
    in which every body moves by r: gap and suspension stretch unchanged."""
    r = np.full(3, 2e-3)
    x = np.zeros(13)
    x[0] = x[2] = x[3] = x[4] = 2e-3
    np.testing.assert_allclose(car.derivative(x, np.zeros(3), r, np.zeros(3)), 0.0, atol=1e-12)
