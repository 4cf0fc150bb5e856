"""LQG design (docs/model.md §6): stability for every load, presets, optimality of the gains."""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from maglev.control.lqg import LQGWeights, design_lqg
from maglev.errors import ParameterError
from maglev.parameters import LOAD_CASES, VehicleParams
from maglev.vehicle import CarModel


@pytest.fixture(scope="module", params=["paper", "robust"])
def ctrl(request):
    return design_lqg(VehicleParams.for_load("normal"), LQGWeights.preset(request.param))


@pytest.mark.parametrize("load", list(LOAD_CASES))
def test_one_design_is_stable_for_all_loads(ctrl, load):
    plant = CarModel.of(VehicleParams.for_load(load))
    assert ctrl.is_stable(plant)
    k_lo, k_hi = ctrl.gain_margin(plant)
    assert k_lo < 1.0 < k_hi                  # the nominal gain lies inside the stable range


def test_gains_solve_the_riccati_equations(ctrl):
    """G and L against scipy's CARE solver, independent of python-control."""
    w = ctrl.weights
    A, B, C = ctrl.A, ctrl.B, ctrl.C
    Q = np.zeros((13, 13))
    for j in range(3):
        Q[2 + j, 2 + j] = 1 / w.gap_ref ** 2
    Q += np.outer(A[5], A[5]) / w.accel_ref ** 2
    R = np.eye(3) / w.voltage_ref ** 2
    P = solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(ctrl.G, np.linalg.solve(R, B.T @ P), rtol=1e-6,
                               atol=1e-8 * np.abs(ctrl.G).max())
    Gw = np.hstack([ctrl.plant.Br, ctrl.plant.Brd])
    W = Gw @ Gw.T * w.process_noise
    V = np.eye(6) * w.sensor_noise
    S = solve_continuous_are(A.T, C.T, W, V)
    np.testing.assert_allclose(ctrl.L, S @ C.T / w.sensor_noise, rtol=1e-5,
                               atol=1e-7 * np.abs(ctrl.L).max())


def bogie_pole_hz(ctrl):
    """Regulated poles of the magnet/bogie modes: all but the cabin's (below 1 Hz)."""
    f = np.abs(ctrl.regulator_poles()) / (2 * np.pi)
    return np.sort(f[f > 1.5])


def test_presets_place_the_bogie_poles_as_the_spec_says():
    paper = design_lqg(weights=LQGWeights.preset("paper"))
    robust = design_lqg(weights=LQGWeights.preset("robust"))
    # "paper" (softness 0.6, calibrated): a soft loop, the bogie poles within 1.5 Hz of the
    # LQR's softest limit, the mirror image of the +17 rad/s pole (2.7 Hz): 3.46-3.96 Hz
    fp = bogie_pole_hz(paper)
    assert 2.4 < fp.min() and fp.max() < 4.5
    # the softest tuning (softness 1): at that limit, 2.65-3.42 Hz
    fs = bogie_pole_hz(design_lqg(weights=LQGWeights.from_softness(1.0)))
    assert 2.4 < fs.min() and fs.max() < 3.6 and fs.max() < fp.min()
    # "robust": bogie poles near 10 Hz
    fr = bogie_pole_hz(robust)
    assert 8.0 < np.median(fr) < 13.0
    # no LQR is slower than the mirror image of the unstable pole
    unstable = np.linalg.eigvals(paper.A).real.max()
    assert np.abs(paper.regulator_poles()).max() > 0.99 * unstable
    # slow Kalman filter for "paper": observer poles of a few Hz
    fo = np.abs(paper.observer_poles()) / (2 * np.pi)
    assert fo.max() < 5.0


def test_softness_interpolates_between_presets():
    mid = LQGWeights.from_softness(0.5)
    lo, hi = LQGWeights.preset("robust"), LQGWeights.from_softness(1.0)
    assert hi.voltage_ref < mid.voltage_ref < lo.voltage_ref
    assert mid.voltage_ref == pytest.approx(np.sqrt(lo.voltage_ref * hi.voltage_ref), rel=1e-12)
    # the presets are points of that scale: robust 0 (3000 V, 1e-3), paper 0.6 (calibrated:
    # 3000^0.4 * 10^0.6 = 97.9 V, 1e-3^0.4 * 1e-6^0.6 = 1.58e-5)
    assert lo.voltage_ref == pytest.approx(3000.0, rel=1e-12)
    assert lo.process_noise == pytest.approx(1e-3, rel=1e-12)
    paper = LQGWeights.preset("paper")
    assert paper == LQGWeights.from_softness(0.6)
    assert paper.voltage_ref == pytest.approx(3000 ** 0.4 * 10 ** 0.6, rel=1e-12)
    assert paper.process_noise == pytest.approx(10 ** (-3 * 0.4 - 6 * 0.6), rel=1e-12)
    with pytest.raises(ParameterError, match="softness"):
        LQGWeights.from_softness(1.5)
    with pytest.raises(ParameterError, match="controller.preset"):
        LQGWeights.preset("fast")
