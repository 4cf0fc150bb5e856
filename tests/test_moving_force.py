"""Tests of maglev.moving_force: Fryba's series against the numerical modal solution."""

import math

import numpy as np
import pytest

from maglev.errors import ParameterError
from maglev.modes import girder_modes, simple_span_modes, static_influence
from maglev.moving_force import (fryba_midspan_deflection, modal_moving_forces,
                                 speed_parameter)

P = 359e3                       # [N]
L = 25.0                        # [m]
M = 2840.0                      # 25 m, DR 1500 [kg/m]
EI = P * L ** 2 * 1500.0 / 48.0
F1 = math.pi / (2 * L ** 2) * math.sqrt(EI / M)
STATIC = P * L ** 3 / (48 * EI)  # = L / 1500


def speed(alpha):
    return alpha * 2.0 * F1 * L


def test_speed_parameter():
    assert speed_parameter(speed(0.3), L, EI, M) == pytest.approx(0.3, rel=1e-13)


def test_fryba_static_limit():
    # quasi-static crossing: the force at midspan gives P L^3/(48 EI). The dynamic part is
    # O(alpha) (free vibration) and O(alpha^2) (quasi-static inertia): measured 1e-6 at
    # alpha = 1e-3, 1e-4 at 1e-2
    for alpha, tol in ((1e-3, 1e-5), (1e-2, 5e-4)):
        V = speed(alpha)
        w = fryba_midspan_deflection(L / (2 * V), P, V, L, EI, M)
        assert abs(w / STATIC - 1.0) < tol
    # the same constant through the modal static influence
    g = static_influence(simple_span_modes(L, EI, M, 199), L / 2, L / 2)
    assert P * g == pytest.approx(STATIC, rel=1e-6)     # tail after k = 199: ~4e-8


def test_fryba_series_against_undamped_formula():
    """The implementation equals the printed undamped series term by term."""
    alpha = 0.37
    V = speed(alpha)
    om, om1 = math.pi * V / L, math.pi ** 2 / L ** 2 * math.sqrt(EI / M)
    t = np.linspace(0.0, L / V, 57)
    w0 = 2 * P * L ** 3 / (math.pi ** 4 * EI)
    ref = sum(w0 * math.sin(j * math.pi / 2) / (j ** 2 * (j ** 2 - alpha ** 2))
              * (np.sin(j * om * t) - alpha / j * np.sin(j ** 2 * om1 * t)) for j in range(1, 41))
    got = fryba_midspan_deflection(t, P, V, L, EI, M, n_terms=40)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * STATIC)


def test_fryba_resonance_is_continuous():
    # alpha = 1 (undamped) uses the limit of the j = 1 term: it must join its neighbours
    T = L / speed(1.0)
    t = np.linspace(0.0, 1.5 * T, 31)
    w1 = fryba_midspan_deflection(t, P, speed(1.0), L, EI, M, n_terms=50)
    w2 = fryba_midspan_deflection(t * (1 + 1e-6), P, speed(1.0) / (1 + 1e-6), L, EI, M,
                                  n_terms=50)
    assert np.all(np.isfinite(w1))
    np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-5 * STATIC)


def test_fryba_before_and_after():
    V = speed(0.3)
    T = L / V
    w = fryba_midspan_deflection(np.array([-0.1, 0.0]), P, V, L, EI, M)
    assert np.all(w == 0.0)
    # continuous when the force leaves: the free vibration starts from the forced state
    a, b = fryba_midspan_deflection(np.array([T, T * (1 + 1e-9)]), P, V, L, EI, M)
    assert abs(a - b) < 1e-6 * STATIC
    # damping makes the free vibration decay: after 20 periods of mode 1 with zeta = 5 %, the
    # envelope is exp(-2 pi 0.05 20) = 2e-3 of its start
    t = T + np.linspace(20.0, 21.0, 50) / F1
    tail = fryba_midspan_deflection(t, P, V, L, EI, M, damping_ratio=0.05)
    assert np.abs(tail).max() < 3e-3 * STATIC


@pytest.mark.parametrize("alpha", [0.1, 0.3, 0.6])
@pytest.mark.parametrize("zeta", [0.0, 0.02])
def test_modal_matches_fryba(alpha, zeta):
    V = speed(alpha)
    T = L / V
    # the whole passage and free vibration after it (0.3 T)
    t = np.linspace(0.0, 1.3 * T, 261)
    modes = simple_span_modes(L, EI, M, 5)
    w_num = modal_moving_forces(modes, [P], [0.0], V, t, [L / 2], damping_ratio=zeta)[:, 0]
    w_ref = fryba_midspan_deflection(t, P, V, L, EI, M, damping_ratio=zeta, n_terms=200)
    peak = np.abs(w_ref).max()
    # 1 % of the peak as asked; the difference is the modal truncation (5 modes vs 200
    # terms; at midspan only j = 1, 3, 5 act, tail ~ sum_(j odd >= 7) j^-4 / (pi^4/96)
    # = 7e-4), measured 4e-4 .. 7e-4
    assert np.abs(w_num - w_ref).max() < 0.01 * peak
    assert np.abs(w_num - w_ref).max() < 1.5e-3 * peak
    # with the same 5 terms, the two differ only by the integration error (rtol 1e-9):
    # measured <= 2e-7 of the peak
    w_ref5 = fryba_midspan_deflection(t, P, V, L, EI, M, damping_ratio=zeta, n_terms=5)
    assert np.abs(w_num - w_ref5).max() < 2e-6 * peak
    # dynamic amplification grows with speed over this range (Fryba's curve peaks near 0.6)
    assert peak > STATIC


def test_modal_several_forces_superpose_and_x0():
    modes = girder_modes(L, 2, EI, M, 4)
    V = speed(0.3)
    t = np.linspace(0.0, 2.5 * L / V, 120)
    s = modes.midspan_positions()
    offsets = np.array([-3.6, 0.0, 3.6])
    forces = np.array([80e3, 90e3, 80e3])
    x0 = 40.0                                 # girder begins at track x = 40 m
    both = modal_moving_forces(modes, forces, offsets + x0, V, t, s, x0=x0)
    parts = sum(modal_moving_forces(modes, [f], [o + x0], V, t, s, x0=x0)
                for f, o in zip(forces, offsets))
    # linearity: the superposition error is the integration tolerance (~1e-9 relative)
    np.testing.assert_allclose(both, parts, rtol=0, atol=1e-7 * np.abs(both).max())
    # x0 only shifts the coordinate: the same result with the girder at x = 0
    at0 = modal_moving_forces(modes, forces, offsets, V, t, s)
    np.testing.assert_allclose(both, at0, rtol=0, atol=1e-7 * np.abs(both).max())
    # a force that never reaches the girder within t adds nothing
    far = modal_moving_forces(modes, np.append(forces, 1e6), np.append(offsets, -1e3), V, t, s)
    np.testing.assert_allclose(far, at0, rtol=0, atol=1e-7 * np.abs(both).max())
    # rest before the first force enters (the front force, offset 3.6, enters at t < 0)
    assert both.shape == (120, 2)
    assert np.all(np.isfinite(both))


def test_modal_quasi_static_two_spans():
    """A slow crossing follows the static influence line of the same modes."""
    modes = girder_modes(L, 2, EI, M, 4)
    V = speed(0.02)
    t = np.linspace(0.0, 2 * L / V, 41)
    # heavy damping removes the free vibration set off by the entry; what is left is the
    # quasi-static response plus an O(alpha) lag
    w = modal_moving_forces(modes, [P], [0.0], V, t, [L / 2], damping_ratio=0.5)[:, 0]
    ref = P * static_influence(modes, V * t, L / 2)
    # lag ~ 2 zeta omega_1 / omega_1^2 * d/dt: (2 zeta alpha) relative ~ 2 % of the peak
    assert np.abs(w - ref).max() < 0.03 * np.abs(ref).max()
    assert w.max() > 0.9 * ref.max()


@pytest.mark.parametrize("call,name", [
    (lambda m: modal_moving_forces(m, [P], [0.0], 0.0, [0.0, 1.0], [12.5]), "V"),
    (lambda m: modal_moving_forces(m, [P], [0.0], 10.0, [0.0, 1.0], [12.5], 1.0),
     "damping_ratio"),
    (lambda m: modal_moving_forces(m, [P, P], [0.0], 10.0, [0.0, 1.0], [12.5]), "forces"),
    (lambda m: modal_moving_forces(m, [P], [0.0], 10.0, [1.0, 0.0], [12.5]), "t"),
    (lambda m: fryba_midspan_deflection(0.1, P, -1.0, L, EI, M), "V"),
    (lambda m: fryba_midspan_deflection(0.1, P, 10.0, L, -EI, M), "EI"),
    (lambda m: fryba_midspan_deflection(0.1, P, 10.0, L, EI, M, n_terms=0), "n_terms"),
    (lambda m: fryba_midspan_deflection(0.1, P, 10.0, L, EI, M, damping_ratio=-0.1),
     "damping_ratio"),
])
def test_bad_parameters(call, name):
    modes = simple_span_modes(L, EI, M, 3)
    with pytest.raises(ParameterError) as exc:
        call(modes)
    assert str(exc.value).startswith(name)


def test_moving_force_dmf_against_fryba():
    """The girder-only DMF of the train (the report's explanation of a DMF above 1.1) equals
    Fryba's series superposed over the train's magnets, on the 40 m span at 120 km/h where
    the coupled runs give 1.133: the closed form and the modal integration are independent;
    1e-3 covers sampling the peak at 3 ms against 1 ms (measured 2e-5)."""
    from maglev import config
    from maglev.moving_force import moving_force_dmf
    from maglev.scenario import build

    sc = build(config.load(None, ["guideway.span_m=40", "train.speed_kmh=120"]))
    F, off, V, g = sc.magnet_forces_static(), sc.offsets, sc.V, sc.girder
    got = moving_force_dmf(sc.line, off, F, V)
    t = np.arange(0.0, (g.span_m - off.min()) / V + 2.0, 1e-3)
    w = sum(fryba_midspan_deflection(t + o / V, Fk, V, g.span_m, g.EI, g.mass_per_length,
                                     g.damping_ratio, n_terms=sc.line.modes.n_modes)
            for Fk, o in zip(F, off))
    static = sc.line.static_midspan_envelope(off, F, np.arange(0.0, 70.0, 0.02))[0]
    assert got == pytest.approx(np.abs(w).max() / static, rel=1e-3)
    # the number docs/model.md §8.2 quotes: above 1.1 without any vehicle dynamics
    assert got == pytest.approx(1.114, abs=2e-3)
    with pytest.raises(ParameterError, match="rigid"):
        moving_force_dmf(build(config.load(None, ["guideway.rigid=true"])).line, off, F, V)
