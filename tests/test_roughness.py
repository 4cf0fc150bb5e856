"""Tests of maglev.roughness: levels, determinism, spline accuracy, spectrum, fade-in, files."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import welch

from maglev.errors import DataFileError, ParameterError
from maglev.roughness import (FRA_WHITE_ABOVE, LEVELS_M, PSD_SHAPES, make_profile, profile_from_csv, psd,
                              smootherstep, synthetic_profile, write_profile_csv, zero_profile)

X0, X1 = -300.0, 400.0          # a short run stretch: lead-in, a few girders, lead-out


@pytest.fixture(scope="module")
def normal():
    return make_profile("normal", 1, x_start=X0, x_end=X1, fade_in_m=50.0)


# -- levels -----------------------------------------------------------------------------------
@pytest.mark.parametrize("level", ["fair", "normal", "poor"])
def test_peak_equals_level(level):
    p = make_profile(level, 1, x_start=X0, x_end=X1, fade_in_m=50.0)
    # peak() is the spline's exact extremum after a linear rescale: only rounding remains.
    assert p.peak() == pytest.approx(LEVELS_M[level], rel=1e-12)
    # Independent check by dense sampling (1 mm): it can miss the true maximum by at most
    # |z''| (dx/2)^2 / 2 <= (2 pi / 1.25 m)^2 peak (0.5 mm)^2 / 2 ~ 3e-6 peak.
    x = np.arange(X0, X1, 1e-3)
    zmax = np.abs(p.z(x)).max()
    assert zmax <= LEVELS_M[level] * (1 + 1e-12)
    assert zmax >= LEVELS_M[level] * (1 - 1e-5)


def test_fair_and_poor_are_normal_rescaled(normal):
    x = np.linspace(X0, X1, 5001)
    zn, sn = normal.z_slope(x)
    for level in ("fair", "poor"):
        p = make_profile(level, 1, x_start=X0, x_end=X1, fade_in_m=50.0)
        k = LEVELS_M[level] / LEVELS_M["normal"]
        z, s = p.z_slope(x)
        # Same spline times a constant: equal to rounding (1e-12 of the peak).
        np.testing.assert_allclose(z, k * zn, rtol=0, atol=1e-12 * LEVELS_M[level])
        np.testing.assert_allclose(s, k * sn, rtol=0, atol=1e-12 * np.abs(s).max())


def test_none_is_zero_whatever_else(tmp_path):
    missing = tmp_path / "not_there.csv"
    for p in (make_profile("none", 7, file=missing, x_start=X0, x_end=X1, fade_in_m=10.0),
              make_profile("none", 7, x_start=X0, x_end=X1),
              synthetic_profile(X0, X1, level="none"), zero_profile(X0, X1)):
        z, s = p.z_slope(np.linspace(X0, X1, 101))
        assert p.peak() == 0.0
        assert not z.any() and not s.any()
        assert (p.x_start, p.x_end) == (X0, X1)


# -- determinism and absolute x -----------------------------------------------------------------
def test_same_seed_same_profile_other_seed_differs():
    x = np.linspace(X0, X1, 2001)
    a = synthetic_profile(X0, X1, seed=5).z(x)
    b = synthetic_profile(X0, X1, seed=5).z(x)
    c = synthetic_profile(X0, X1, seed=6).z(x)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.3 * LEVELS_M["normal"]


def test_default_profile_is_pinned():
    # Regression values of the documented default (FRA-white above 0.2 cycles/m, 1.25-100 m,
    # 1000 frequencies, seed 1): a change of the rng use or of the algorithm changes every
    # run's roughness. (The frequencies and phases do not depend on the PSD; the values do:
    # with the knee at 0.12 they were -6.9708e-4, -2.4898e-3, 5.8206e-4, 1.3871e-3; at 0.18
    # -1.05318e-3, -2.59146e-3, 6.59410e-4, 1.47446e-3.)
    # rtol 1e-9 leaves room for BLAS summation order on other machines (~1e-14).
    p = synthetic_profile(-200.0, 300.0, "normal", seed=1)
    np.testing.assert_allclose(p.spectral.W[:2], [0.01002247737217032, 0.01008584068940663],
                               rtol=1e-12)
    np.testing.assert_allclose(p.spectral.phi[:2], [3.407537905819303, 6.081391125181895],
                               rtol=1e-12)
    np.testing.assert_allclose(
        p.z(np.array([-150.0, 0.0, 12.5, 250.0])),
        [-0.001121934950174162, -0.00258283235170986, 0.0006752926593966968,
         0.0014736265957517663],
        rtol=1e-9)


@pytest.mark.parametrize("longer_start", [-900.0, -937.37])
def test_longer_lead_in_keeps_shape(longer_start):
    x = np.linspace(X0 + 1.0, X1 - 1.0, 3001)
    short = synthetic_profile(X0, X1, level=None)
    long_ = synthetic_profile(longer_start, X1, level=None)
    # Unscaled: the same absolute-x sum at the same absolute nodes; the two splines differ
    # only through their end conditions, whose influence decays by 0.27 per node (1 m = 20
    # nodes away: < 1e-11) -> agree to 1e-10 of the peak.
    np.testing.assert_allclose(long_.z(x), short.z(x), rtol=0, atol=1e-10 * short.peak())
    # Scaled: only the peak scaling differs, so z_long / z_short is one constant.
    zs = synthetic_profile(X0, X1, level="normal").z(x)
    zl = synthetic_profile(longer_start, X1, level="normal").z(x)
    m = np.abs(zs) > 0.1 * LEVELS_M["normal"]
    ratio = zl[m] / zs[m]
    assert np.ptp(ratio) < 1e-8 * ratio.mean()
    assert ratio.mean() <= 1.0 + 1e-12       # the longer stretch's peak cannot be lower


# -- spline accuracy ------------------------------------------------------------------------------
def test_slope_matches_finite_difference(normal):
    rng = np.random.default_rng(0)
    x = rng.uniform(X0 + 1.0, X1 - 1.0, 500)
    h = 1e-5
    fd = (normal.z(x + h) - normal.z(x - h)) / (2 * h)
    s = normal.slope(x)
    # Central-difference truncation h^2/6 |z'''| with |z'''| <= (2 pi/1.25)^2 |z'|_max per
    # wave: ~4e-9 relative; rounding eps |z| / h ~ 1e-13: tolerance 1e-7 of max |slope|.
    np.testing.assert_allclose(s, fd, rtol=0, atol=1e-7 * np.abs(s).max())


def test_spline_matches_spectral_sum(normal):
    p = normal
    x = np.linspace(X0 + 60.0, X1, 4001)          # beyond the fade-in: spline of the pure sum
    z_exact = p.scale * p.spectral(x)
    s_exact = p.scale * p.spectral.derivative(x)
    z, s = p.z_slope(x)
    # Cubic-spline errors at node spacing h = 0.05 m for the shortest wave (1.25 m,
    # kh = 0.25): value (5/384)(kh)^4 = 5e-5, slope (1/24)(kh)^3 = 7e-4, relative to that
    # wave's amplitude and slope, which are below the profile's peak and max slope.
    np.testing.assert_allclose(z, z_exact, rtol=0, atol=1e-4 * p.peak())
    np.testing.assert_allclose(s, s_exact, rtol=0, atol=1e-3 * np.abs(s_exact).max())
    # At a few single points, both against the analytic sum (same tolerances).
    for xi in (0.0, 12.34, 133.0):
        zi, si = p.z_slope(xi)
        assert zi.shape == () and si.shape == ()
        assert abs(zi - p.scale * p.spectral(xi)) < 1e-4 * p.peak()
        assert abs(si - p.scale * p.spectral.derivative(xi)) < 1e-3 * np.abs(s_exact).max()


def test_continuous_value_and_slope_at_breaks(normal):
    b = normal.breaks[1:-1]
    eps = 1e-9
    zl, sl = normal.z_slope(b - eps)
    zr, sr = normal.z_slope(b + eps)
    smax = np.abs(normal.slope(np.linspace(X0, X1, 20001))).max()
    # Across 2e-9 m, z moves by <= 2e-9 max|z'|, z' by <= 2e-9 max|z''| (~ 25 max|z'| / m).
    assert np.abs(zr - zl).max() <= 2e-9 * smax * 1.01 + 1e-18
    assert np.abs(sr - sl).max() <= 2e-9 * 30 * smax + 1e-15


# -- spectrum -----------------------------------------------------------------------------------
@pytest.mark.parametrize("shape", PSD_SHAPES)
def test_spectrum_follows_psd_shape(shape):
    L, fs = 8000.0, 4.0                     # 8 km sampled at 0.25 m: Nyquist 2 cycles/m
    p = synthetic_profile(0.0, L, level=None, seed=3, psd_shape=shape)
    x, z = p.samples(1.0 / fs)
    f, P = welch(z, fs=fs, nperseg=8192)    # 2 km segments: resolution 5e-4 cycles/m
    # The sum's amplitudes are sqrt(2 S dW) times one constant K: total variance / band
    # integral of S (independent of the binning used inside the module).
    band_int = quad(lambda w: float(psd(w, shape)), 0.01, 0.8, points=[0.0233, FRA_WHITE_ABOVE, 0.131],
                    limit=200)[0]
    K = np.sum(p.spectral.amp ** 2 / 2) / band_int
    edges = np.geomspace(0.0125, 0.8, 13)   # 12 bands of 11 ... 480 Welch bins
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi)
        ratio = P[m].sum() / (K * psd(f[m], shape)).sum()
        # 7 half-overlapping Welch segments and, in the lowest band, ~30 cosines: band power
        # scatters by ~10 % (observed 0.88-1.04 for this seed); a factor 1.3 either way
        # still catches a wrong PSD slope (W^-2 vs white differs by 1.8 per band at the top).
        assert 1 / 1.3 < ratio < 1.3, (lo, hi, ratio)
    tot = P.sum()
    # No power outside the band: above it only spline imaging (< 1e-12 observed), below it
    # Hann leakage from the 100 m waves (3e-5 observed).
    assert P[f > 0.9].sum() < 1e-9 * tot
    assert P[(f > 0) & (f < 0.006)].sum() < 1e-3 * tot


def test_psd_shapes():
    W = np.array([0.01, 0.05, 0.1, 0.12, 0.2, 0.3, 0.5, 0.8])
    fra = psd(W, "fra")
    white = psd(W)
    below = W <= FRA_WHITE_ABOVE
    assert below.sum() >= 4 and (~below).sum() >= 3       # both sides of the knee tested
    np.testing.assert_array_equal(white[below], fra[below])
    np.testing.assert_allclose(white[~below], psd(FRA_WHITE_ABOVE, "fra"), rtol=1e-15)
    assert np.all(np.diff(fra) < 0)                  # decreasing over the band
    # Closed form at W = W2 = 0.131: S = (W2^2 + W1^2) / (2 W2^4).
    w1, w2 = 0.0233, 0.131
    assert psd(w2, "fra") == pytest.approx((w2 ** 2 + w1 ** 2) / (2 * w2 ** 4), rel=1e-14)
    with pytest.raises(ParameterError, match="W must be > 0"):
        psd([0.0, 0.1])


# -- fade-in ---------------------------------------------------------------------------------------
def test_fade_in_starts_from_zero_and_joins_smoothly():
    fade = 50.0
    p = synthetic_profile(X0, X1, "normal", seed=2, fade_in_m=fade)
    q = synthetic_profile(X0, X1, None, seed=2)                 # unfaded, unscaled
    z0, s0 = p.z_slope(X0)
    # The start node's value is w(0) z_s = 0 and the spline is clamped to slope 0 there.
    assert abs(z0) < 1e-15 * p.peak() and abs(s0) < 1e-15
    # Early in the ramp w(u) ~ 10 u^3: at u = 0.02, |z| <= 8e-5 * (unscaled max) * scale.
    assert abs(p.z(X0 + 0.02 * fade)) <= 1e-4 * q.peak() * p.scale
    # Inside the ramp the profile is the ramp times the unfaded one (spline error 1e-4 peak).
    x = np.linspace(X0, X0 + fade, 2001)
    w, _ = smootherstep((x - X0) / fade)
    np.testing.assert_allclose(p.z(x), p.scale * w * q.z(x), rtol=0, atol=1e-4 * p.peak())
    # Beyond it, the unfaded one times the scale (the spline's end effects decay within 1 m).
    x = np.linspace(X0 + fade + 1.0, X1, 2001)
    np.testing.assert_allclose(p.z(x), p.scale * q.z(x), rtol=0, atol=1e-10 * p.peak())
    # No jump anywhere in the ramp: consecutive 1 cm samples of z and z' differ by at most
    # max|z'| dx and max|z''| dx (|z''| <= (2 pi / 1.25)^2 max|z|).
    x = np.arange(X0, X0 + fade + 5.0, 0.01)
    z, s = p.z_slope(x)
    assert np.abs(np.diff(z)).max() <= np.abs(s).max() * 0.01 * 1.01
    assert np.abs(np.diff(s)).max() <= (2 * math.pi / 1.25) ** 2 * p.peak() * 0.01


# -- files ------------------------------------------------------------------------------------
def _measured_file(path, x0=-100.0, x1=500.0, dx=1.25, header=True):
    x = np.arange(x0, x1 + dx / 2, dx)
    rng = np.random.default_rng(11)
    z = 2e-3 * np.sin(2 * np.pi * x / 37.0) + 5e-4 * rng.standard_normal(x.size)
    lines = ["# measured by versine, 1.25 m pitch"] + (["x_m,z_m"] if header else [])
    lines += [f"{float(a)!r},{float(b)!r}" for a, b in zip(x, z)]
    path.write_text("\n".join(lines) + "\n")
    return x, z


def test_spline_passes_through_measured_points(tmp_path):
    f = tmp_path / "measured.csv"
    x, z = _measured_file(f)
    p = profile_from_csv(f)
    assert (p.x_start, p.x_end) == (x[0], x[-1])
    np.testing.assert_array_equal(p.z(x), z)             # exact, every point incl. the last
    # Between the points it is a C1 curve whose slope is that of the spline's own values.
    xm = x[:-1] + 0.6
    fd = (p.z(xm + 1e-6) - p.z(xm - 1e-6)) / 2e-6
    np.testing.assert_allclose(p.slope(xm), fd, rtol=0, atol=1e-6 * np.abs(fd).max())
    assert p.level is None and p.peak() >= np.abs(z).max()


def test_non_uniform_file_uses_binary_search(tmp_path):
    f = tmp_path / "uneven.csv"
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.uniform(0.8, 1.7, 200)) - 50.0
    z = 1e-3 * np.cos(x / 5.0)
    f.write_text("".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(x, z)))
    p = profile_from_csv(f)
    assert p._grid is None
    np.testing.assert_array_equal(p.z(x), z)
    # A smooth cosine sampled at ~1.25 m: the spline follows it to (5/384) h^4 / 5^4 ~ 1e-4
    # of its amplitude (h <= 1.7 m), and its slope to (1/24) h^3 / 5^3 ~ 2e-3 (x 1/5 m).
    xm = np.linspace(x[3], x[-4], 3001)
    np.testing.assert_allclose(p.z(xm), 1e-3 * np.cos(xm / 5.0), rtol=0, atol=2e-7)
    np.testing.assert_allclose(p.slope(xm), -2e-4 * np.sin(xm / 5.0), rtol=0, atol=1e-6)


def test_make_profile_positional_call_and_required_stretch():
    a = make_profile("fair", 3, None, X0, X1, 20.0)
    b = make_profile("fair", seed=3, x_start=X0, x_end=X1, fade_in_m=20.0)
    xs = np.linspace(X0, X1, 101)
    np.testing.assert_array_equal(a.z(xs), b.z(xs))
    with pytest.raises(ParameterError, match="x_start and x_end"):
        make_profile("fair", 3)


def test_file_without_header_and_with_level(tmp_path):
    f = tmp_path / "noheader.csv"
    x, z = _measured_file(f, header=False)
    p = profile_from_csv(f, level="fair", x_start=-50.0, x_end=300.0)
    assert p.peak() == pytest.approx(LEVELS_M["fair"], rel=1e-12)
    given = profile_from_csv(f)
    xs = np.linspace(-50.0, 300.0, 1001)
    # Same spline, rescaled by one factor: equal to rounding.
    np.testing.assert_allclose(p.z(xs), given.z(xs) * p.scale, rtol=0, atol=1e-15)


def test_csv_round_trip(tmp_path, normal):
    f = tmp_path / "profile.csv"
    write_profile_csv(normal, f, dx=0.25)
    xw, zw = normal.samples(0.25)
    back = profile_from_csv(f)                                # level None: as written
    np.testing.assert_array_equal(back.z(xw), zw)             # 17 digits: bit-exact
    assert (back.x_start, back.x_end) == (X0, X1)
    # Between samples, the 0.25 m spline misses the 0.05 m one by the spline error at
    # kh = 2 pi 0.25/1.25 for the shortest wave: (5/384)(kh)^4 ~ 2 % of its amplitude.
    xm = np.linspace(X0, X1, 7777)
    np.testing.assert_allclose(back.z(xm), normal.z(xm), rtol=0, atol=0.02 * normal.peak())
    scaled = profile_from_csv(f, level="poor")
    assert scaled.peak() == pytest.approx(LEVELS_M["poor"], rel=1e-12)
    np.testing.assert_allclose(scaled.z(xw), zw * LEVELS_M["poor"] / back.peak(),
                               rtol=1e-13, atol=1e-18)


def test_make_profile_with_file(tmp_path):
    f = tmp_path / "measured.csv"
    x, z = _measured_file(f)
    as_given = make_profile(None, 1, file=f, x_start=-80.0, x_end=450.0)
    m = (x >= -80.0) & (x <= 450.0)
    np.testing.assert_array_equal(as_given.z(x[m]), z[m])
    assert as_given.peak() <= profile_from_csv(f).peak()     # peak over the sub-stretch
    leveled = make_profile("normal", 1, file=str(f), x_start=-80.0, x_end=450.0)
    assert leveled.peak() == pytest.approx(LEVELS_M["normal"], rel=1e-12)
    with pytest.raises(ParameterError, match="roughness.level"):
        make_profile(None, 1, x_start=X0, x_end=X1)            # synthetic needs a level


def test_file_with_fade_in(tmp_path):
    f = tmp_path / "measured.csv"
    x, z = _measured_file(f)
    fade = 40.0
    p = profile_from_csv(f, fade_in_m=fade, x_start=-90.0, x_end=480.0)
    z0, s0 = p.z_slope(-90.0)
    assert abs(z0) < 1e-18 and abs(s0) < 1e-15
    # Beyond the ramp: the file's spline resampled at 0.05 m; a cubic spline reproduces the
    # file's spline to (5/384) h^4 |z''''| (jumps of z''' at 1.25 m knots): 1e-6 of max |z|.
    m = (x > -90.0 + fade + 2.0) & (x < 478.0)
    np.testing.assert_allclose(p.z(x[m]), z[m], rtol=0, atol=1e-6 * np.abs(z).max())


@pytest.mark.parametrize("content, fragment", [
    ("x_m,z_m\n0,0\n1,abc\n2,0\n3,0\n", "line 3"),          # non-numeric
    ("0,0\n1,nan\n2,0\n3,0\n", "line 2"),                    # non-finite
    ("0,0\n1,0\n2,0\n", "3 data points"),                     # too few
    ("0,0\n1,0\n1,0\n3,0\n4,0\n", "line 3"),                 # repeated x
    ("0,0\n2,0\n1,0\n3,0\n4,0\n", "line 3"),                 # decreasing x
    ("0,0\n1,0,5\n2,0\n3,0\n", "line 2"),                    # three columns
    ("0 0\n1 0\n2 0\n3 0\n", "line 1"),                      # not comma separated
    ("# only a comment\nx_m,z_m\n", "0 data points"),        # no data
])
def test_malformed_file_raises_naming_file(tmp_path, content, fragment):
    f = tmp_path / "bad_profile.csv"
    f.write_text(content)
    with pytest.raises(DataFileError) as ei:
        profile_from_csv(f)
    msg = str(ei.value)
    assert str(f) in msg and fragment in msg and "\n" not in msg


def test_missing_file_raises_naming_file(tmp_path):
    f = tmp_path / "nowhere.csv"
    with pytest.raises(DataFileError, match="nowhere.csv: not found"):
        make_profile("normal", 1, file=f, x_start=X0, x_end=X1)


# -- parameter checks -----------------------------------------------------------------------
def test_unknown_level_and_shape_list_choices():
    with pytest.raises(ParameterError) as ei:
        make_profile("bad", 1, x_start=X0, x_end=X1)
    assert all(repr(k) in str(ei.value) for k in LEVELS_M)
    with pytest.raises(ParameterError) as ei:
        make_profile("normal", 1, x_start=X0, x_end=X1, psd_shape="iso")
    assert all(repr(k) in str(ei.value) for k in PSD_SHAPES)
    with pytest.raises(ParameterError) as ei:
        psd(0.1, "iso")
    assert "'fra-white'" in str(ei.value)
    with pytest.raises(ParameterError, match="roughness.seed"):
        synthetic_profile(X0, X1, seed=-1)
    with pytest.raises(ParameterError, match="fade_in_m"):
        synthetic_profile(X0, X1, fade_in_m=X1 - X0 + 1.0)
    with pytest.raises(ParameterError, match="x_end"):
        synthetic_profile(10.0, 10.0)


def test_check_covers_refuses_too_short_profile(tmp_path, normal):
    normal.check_covers(X0, X1)                               # its own stretch is fine
    normal.check_covers(X0 - 1e-12, X1)                       # rounding of x_c + a_j
    with pytest.raises(ParameterError) as ei:
        normal.check_covers(-500.0, 100.0)
    assert "[-500, 100]" in str(ei.value) and "[-300, 400]" in str(ei.value)
    with pytest.raises(ParameterError, match="outside the stretch"):
        normal.z(np.array([0.0, X1 + 1.0]))
    f = tmp_path / "measured.csv"
    _measured_file(f)
    p = profile_from_csv(f)
    with pytest.raises(DataFileError) as ei:
        p.check_covers(-200.0, 600.0)
    assert str(f) in str(ei.value) and "[-200, 600]" in str(ei.value)
    with pytest.raises(DataFileError, match=r"\[-200, 400\]"):
        make_profile(None, 1, file=f, x_start=-200.0, x_end=400.0)


# -- hot path -------------------------------------------------------------------------------------
def test_z_slope_hot_path(normal):
    x = np.linspace(X0 + 10, X1 - 10, 12).reshape(2, 6)       # 2 cars x 6 magnets
    z, s = normal.z_slope(x)
    assert z.shape == s.shape == (2, 6)
    np.testing.assert_array_equal(z, normal.z(x.ravel()).reshape(2, 6))
    assert normal._grid is not None                           # integer-division lookup in use
    # (its cost, ~20 us a call, is measured by benchmarks/step_cost.py, never by a test)
