"""The reported figures: the max gap counts the peaks between samples."""

import numpy as np

from maglev.metrics import _interval_peaks


def test_peaks_between_samples_from_values_and_rates():
    """A sine sampled at 20 points a period, at phases where the samples miss its peak by
    0.26 % and 1.1 %: the cubic through values and rates finds it to 3e-5 (measured 1.3e-5,
    2.5e-5; the Hermite's error is of order (h w)^4 / 384 ~ 1e-4)."""
    w = 2 * np.pi * 1.3
    t = np.linspace(0.0, 1.0, 27)
    phase = np.array([0.7, 0.15])
    z = 2e-3 * np.sin(w * t[:, None] + phase)
    zd = 2e-3 * w * np.cos(w * t[:, None] + phase)
    peak = _interval_peaks(t, z, zd).max(axis=0)
    assert np.all(np.abs(z).max(axis=0) < 2e-3 * (1 - 2e-3))
    np.testing.assert_allclose(peak, 2e-3, rtol=3e-5)
    assert np.all(peak <= 2e-3 * (1 + 1e-12))


def test_no_peak_inside_a_monotonic_interval():
    t = np.array([0.0, 1.0])
    z = np.array([[0.0], [1.0]])
    zd = np.array([[1.0], [1.0]])            # a straight line: the extremes are at the ends
    assert _interval_peaks(t, z, zd).max() == 0.0
