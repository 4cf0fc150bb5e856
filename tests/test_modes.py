"""Tests of maglev.modes: girder frequencies, shapes, static influence and the modal-data file."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from maglev.errors import DataFileError, ParameterError
from maglev.modes import (ModeSet, continuous_span_modes, girder_modes, read_modes_file,
                          simple_span_modes, static_influence, write_modes_file)

P_DR = 359e3          # deflection-ratio load of Table 2 [N]
L25 = 25.0
M25 = 2840.0          # 25 m, DR 1500 [kg/m]


def ei_from_dr(L, dr):
    """EI = P L^2 DR / 48 (docs/model.md §4)."""
    return P_DR * L ** 2 * dr / 48.0


EI25 = ei_from_dr(L25, 1500.0)

# (L [m], DR, m [t/m], f_1 [Hz]) of the paper's Table 2
TABLE2 = [(25, 500, 2.25, 2.56), (25, 1000, 2.59, 3.38), (25, 1500, 2.84, 3.95),
          (25, 2000, 3.04, 4.41), (25, 2500, 3.21, 4.80), (25, 3000, 3.36, 5.13),
          (20, 1500, 2.57, 5.19), (30, 1500, 3.09, 3.15), (35, 1500, 3.34, 2.60),
          (40, 1500, 3.58, 2.20)]


def gauss_nodes(length, n_sub, order=6):
    """Composite Gauss-Legendre nodes and weights on n_sub equal sub-intervals of [0, length]."""
    g, w = np.polynomial.legendre.leggauss(order)
    h = length / n_sub
    mid = (np.arange(n_sub) + 0.5) * h
    return (mid[:, None] + 0.5 * h * g[None, :]).ravel(), np.tile(0.5 * h * w, n_sub)


# ------------------------------------------------------------------ Table 2 / simple span

@pytest.mark.parametrize("L,dr,m_t,f1_table", TABLE2)
def test_table2_first_frequency(L, dr, m_t, f1_table):
    modes = simple_span_modes(L, ei_from_dr(L, dr), m_t * 1000.0, 3)
    f1 = modes.frequencies_hz[0]
    # docs/model.md §4: Table 2 within 1 % (the table is printed to 3 digits)
    assert abs(f1 / f1_table - 1.0) < 0.01
    # and the ModeSet's frequency is exactly the closed form pi/(2 L^2) sqrt(EI/m)
    closed = math.pi / (2 * L ** 2) * math.sqrt(ei_from_dr(L, dr) / (m_t * 1000.0))
    assert f1 == pytest.approx(closed, rel=1e-13)
    # higher modes of a simple span scale as k^2
    assert modes.frequencies_hz == pytest.approx(f1 * np.array([1.0, 4.0, 9.0]), rel=1e-13)


def test_resonance_speeds_25m_dr1500():
    f1 = simple_span_modes(L25, EI25, M25, 1).frequencies_hz[0]
    # paper section 4.1 gives 355.5 and 51.2 km/h; 0.5 % leaves room for its rounding of f_1
    assert abs(f1 * L25 * 3.6 / 355.5 - 1.0) < 0.005
    assert abs(f1 * 3.6 * 3.6 / 51.2 - 1.0) < 0.005


def test_simple_span_is_exact_sine():
    modes = simple_span_modes(L25, EI25, M25, 4)
    s = np.linspace(0.0, L25, 11)
    k = np.arange(1, 5)
    a = math.sqrt(2.0 / (M25 * L25))
    np.testing.assert_allclose(modes.phi(s), a * np.sin(np.outer(s, k) * math.pi / L25),
                               atol=1e-15)
    np.testing.assert_allclose(modes.dphi(s),
                               a * k * math.pi / L25 * np.cos(np.outer(s, k) * math.pi / L25),
                               atol=1e-15)
    assert modes.length == L25 and modes.n_spans == 1 and modes.n_modes == 4


# ------------------------------------------------------------------ continuous girders

def lam_L(modes):
    """Frequency parameters lambda L with omega = lambda^2 sqrt(EI/m)."""
    return np.sqrt(modes.omega / math.sqrt(EI25 / M25)) * modes.span_m


def test_two_span_frequency_parameters():
    modes = girder_modes(L25, 2, EI25, M25, 6)
    lam = lam_L(modes)[:2]
    # tabulated values (Blevins), 0.5 % as asked
    np.testing.assert_allclose(lam, [3.1416, 3.9266], rtol=0.005)
    # tighter: mode 1 is the simple-span mode (pi) and mode 2 the root of tan x = tanh x
    # (a clamped-pinned span); the default 24 elements/span give lambda to 2.5e-7 (measured)
    exact2 = brentq(lambda x: math.tan(x) - math.tanh(x), 3.5, 4.5)
    np.testing.assert_allclose(lam, [math.pi, exact2], rtol=1e-6)


def test_three_span_frequency_parameters():
    modes = girder_modes(L25, 3, EI25, M25, 6)
    lam = lam_L(modes)[:3]
    np.testing.assert_allclose(lam, [3.1416, 3.5564, 4.2975], rtol=0.005)
    # the table has 5 digits: half a unit of the last is 1.4e-5 relative at 3.5564
    np.testing.assert_allclose(lam, [3.14159, 3.5564, 4.2975], rtol=2e-5)


@pytest.mark.parametrize("n_spans,n_modes", [(1, 12), (2, 12), (3, 18)])
def test_default_mesh_converged(n_spans, n_modes):
    """The default mesh converges every requested frequency to well under 0.1 %."""
    coarse = continuous_span_modes(L25, n_spans, EI25, M25, n_modes)
    if n_spans == 1:
        k = np.arange(1, n_modes + 1)
        ref = (k * math.pi / L25) ** 2 * math.sqrt(EI25 / M25)
    else:
        # Hermite elements converge as h^4 from above: a mesh twice as fine is ~16x closer
        eps = int(coarse.source.split()[1])
        ref = continuous_span_modes(L25, n_spans, EI25, M25, n_modes, 2 * eps).omega
    err = np.abs(coarse.omega / ref - 1.0)
    assert err.max() < 5e-5          # measured 1.6e-5 .. 2.3e-5 for the highest mode
    assert np.all(coarse.omega >= ref * (1 - 1e-9))   # consistent mass: upper bounds


def test_continuous_span_sign_and_supports():
    for ns in (2, 3):
        modes = girder_modes(L25, ns, EI25, M25, 3 * ns)
        # deterministic sign: positive slope at s = 0
        assert np.all(modes.dphi(0.0) > 0.0)
        # w = 0 at every support (support DOFs are removed; the cubic evaluated at the far end
        # of an element leaves roundoff only)
        peak = np.abs(modes.phi(np.linspace(0, modes.length, 999))).max()
        assert np.abs(modes.phi(modes.support_positions())).max() < 1e-14 * peak
        np.testing.assert_allclose(modes.midspan_positions(), (np.arange(ns) + 0.5) * L25)
        assert modes.length == ns * L25


# ------------------------------------------------------------------ normalisation and slopes

@pytest.mark.parametrize("n_spans", [1, 2, 3])
def test_mass_normalisation(n_spans):
    modes = girder_modes(L25, n_spans, EI25, M25, 5 * n_spans)
    # 6-point Gauss on 480 sub-intervals per span: every FE element (a divisor of 480 here:
    # 40 or 24 per span) is split into whole sub-intervals, so the degree-6 integrand is
    # integrated exactly; for the sine modes the quadrature error is ~1e-15.
    s, w = gauss_nodes(modes.length, 480 * n_spans)
    phi = modes.phi(s)
    mass = M25 * (phi * w[:, None]).T @ phi
    np.testing.assert_allclose(mass, np.eye(modes.n_modes), atol=1e-10)


@pytest.mark.parametrize("n_spans", [1, 2, 3])
def test_slopes_match_finite_differences(n_spans):
    modes = girder_modes(L25, n_spans, EI25, M25, 6 * n_spans)
    s = np.linspace(0.3, modes.length - 0.3, 997)
    h = 1e-4
    fd = (modes.phi(s + h) - modes.phi(s - h)) / (2 * h)
    d = modes.dphi(s)
    # central difference error h^2 phi'''/6 ~ 4e-9 relative for the 6th half-wave per span;
    # the FE shapes are only C1 at element nodes, adding h*|jump phi''|/4 (measured 1e-7)
    assert np.abs(fd - d).max() < 1e-6 * np.abs(d).max()


def test_phi_dphi_api():
    for modes in (simple_span_modes(L25, EI25, M25, 4), girder_modes(L25, 3, EI25, M25, 7)):
        s = np.array([-1.0, 0.0, 3.3, modes.length, modes.length + 1e-9, 500.0])
        p, d = modes.phi_dphi(s)
        assert p.shape == d.shape == (6, modes.n_modes)
        np.testing.assert_array_equal(p, modes.phi(s))
        np.testing.assert_array_equal(d, modes.dphi(s))
        # off the girder: zero; at both ends: zero deflection, non-zero slope (inclusive ends)
        assert np.all(p[[0, 4, 5]] == 0.0) and np.all(d[[0, 4, 5]] == 0.0)
        assert np.abs(p[[1, 3]]).max() < 1e-15
        assert np.all(np.abs(d[[1, 3]]) > 0.0)
        # scalar -> (n_modes,)
        assert modes.phi(3.3).shape == (modes.n_modes,)
        np.testing.assert_array_equal(modes.phi(3.3), p[2])
        # truncation keeps the first modes unchanged
        t = modes.truncated(2)
        assert isinstance(t, ModeSet) and t.n_modes == 2
        np.testing.assert_array_equal(t.omega, modes.omega[:2])
        np.testing.assert_array_equal(t.phi(s), p[:, :2])
        assert np.all(np.diff(modes.omega) > 0.0)
        assert modes.frequencies_hz == pytest.approx(modes.omega / (2 * math.pi))


def test_from_piecewise_cubic_reproduces_fe_modes():
    from scipy.interpolate import CubicSpline
    modes = girder_modes(L25, 2, EI25, M25, 4)
    x = np.linspace(0.0, modes.length, 401)
    pp = CubicSpline(x, modes.phi(x), axis=0, bc_type="natural")
    again = ModeSet.from_piecewise_cubic(pp.x, pp.c, modes.omega, L25, 2, M25, "spline")
    s = np.linspace(0.0, modes.length, 777)
    # spline of the FE shapes at 200 samples per span: ~1e-7 of the peak for 4 modes
    np.testing.assert_allclose(again.phi(s), modes.phi(s), atol=1e-6 * np.abs(modes.phi(s)).max())
    with pytest.raises(ParameterError, match="coefficients"):
        ModeSet.from_piecewise_cubic(pp.x[:-1], pp.c, modes.omega, L25, 2, M25)


# ------------------------------------------------------------------ static influence

def test_static_simple_span_midspan():
    modes = simple_span_modes(L25, EI25, M25, 10)
    exact = L25 ** 3 / (48.0 * EI25)
    got = static_influence(modes, L25 / 2, L25 / 2)
    # modal sum (2 L^3/(pi^4 EI)) sum_(k odd <= 9) k^-4; the missing tail sum_(k odd >= 11)
    # k^-4 / (pi^4/96) = 1.6e-4 relative, from below
    tail = 1.0 - sum(k ** -4.0 for k in range(1, 10, 2)) / (math.pi ** 4 / 96)
    assert got == pytest.approx(exact * (1 - tail), rel=1e-12)
    assert abs(got / exact - 1.0) < 0.005
    # the Table 2 definition: DR = L / delta under 359 kN at midspan
    assert L25 / (P_DR * got) == pytest.approx(1500.0, rel=0.005)


def test_static_two_span_midspan():
    modes = girder_modes(L25, 2, EI25, M25, 20)
    exact = 23.0 / 1536.0 * L25 ** 3 / EI25
    got = static_influence(modes, L25 / 2, L25 / 2)
    # truncation with 20 modes (10 per span): measured -2.1e-4 (-9.9e-4 with 10, -3e-3 with 6);
    # the under-load deflection converges as ~n^-3
    assert abs(got / exact - 1.0) < 0.005
    assert abs(got / exact - 1.0) < 5e-4


def test_static_fe_cross_check_all_modes():
    """With every FE mode, the modal static sum equals the FE static solution K^-1, which
    Hermite elements give exactly at the nodes for point loads at nodes."""
    eps = 8
    nf = 2 * (2 * eps + 1) - 3          # free DOFs of 2 spans: w fixed at 3 supports
    modes = continuous_span_modes(L25, 2, EI25, M25, nf, elements_per_span=eps)
    g = static_influence(modes, [L25 / 2], [L25 / 2, 1.5 * L25])
    # loaded span 23/1536, other span's midspan lifted by 3/512 = 9/1536 (moment -3PL/32 at B)
    np.testing.assert_allclose(g[:, 0], np.array([23.0, -9.0]) / 1536.0 * L25 ** 3 / EI25,
                               rtol=1e-9)
    assert g.shape == (2, 1)


def test_static_influence_shapes_and_symmetry():
    modes = girder_modes(L25, 3, EI25, M25, 12)
    s = np.array([5.0, 20.0, 40.0, 70.0])
    g = static_influence(modes, s, s)
    assert g.shape == (4, 4)
    np.testing.assert_allclose(g, g.T, rtol=1e-12)            # Maxwell-Betti
    assert static_influence(modes, s, 5.0).shape == (4,)
    assert np.ndim(static_influence(modes, 5.0, 5.0)) == 0
    assert np.all(np.diag(g) > 0.0)                            # downward load, downward sag


# ------------------------------------------------------------------ modal-data file

@pytest.mark.parametrize("n_spans", [1, 2, 3])
def test_file_round_trip(tmp_path, n_spans):
    modes = continuous_span_modes(L25, n_spans, EI25, M25, 4 * n_spans)
    path = tmp_path / "modes.csv"
    write_modes_file(modes, path)
    back = read_modes_file(path)
    assert (back.n_spans, back.span_m, back.length, back.mass_per_length) == \
        (n_spans, L25, n_spans * L25, M25)
    # frequencies are written with 17 digits
    np.testing.assert_allclose(back.omega, modes.omega, rtol=1e-14)
    s = np.linspace(0.0, modes.length, 2001)
    p, d = modes.phi_dphi(s)
    pb, db = back.phi_dphi(s)
    peak_p = np.abs(p).max(axis=0)
    peak_d = np.abs(d).max(axis=0)
    # the spline through 201 samples (>= 16 per half-wave here) reproduces the FE shapes to
    # ~1e-5 and slopes to ~3e-4 of their peaks; slopes are worse because the FE interpolant
    # is only C1 (phi'' jumps at element nodes) while the spline is C2
    assert np.all(np.abs(pb - p).max(axis=0) < 1e-4 * peak_p)
    assert np.all(np.abs(db - d).max(axis=0) < 1e-3 * peak_d)


def test_file_round_trip_exact_modes_and_renormalisation(tmp_path):
    modes = simple_span_modes(L25, EI25, M25, 3)
    path = tmp_path / "scaled.csv"
    write_modes_file(modes, path)
    # scale every shape by 3 and drop the mass comment, as an un-normalised FE export
    lines = []
    for line in path.read_text().splitlines():
        if line.startswith("# mass_per_length"):
            continue
        f = line.split(",")
        if f[0] not in ("x_m", "frequency_hz") and not line.startswith("#"):
            f = [f[0]] + [repr(3.0 * float(v)) for v in f[1:]]
        lines.append(",".join(f))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFileError, match="mass per length"):
        read_modes_file(path)
    back = read_modes_file(path, mass_per_length=M25)
    s, w = gauss_nodes(L25, 200)
    phi = back.phi(s)
    # natural spline through 201 samples of sin: integral error ~1e-9
    np.testing.assert_allclose(M25 * (phi * w[:, None]).T @ phi, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(back.phi(s), modes.phi(s), atol=1e-6 * modes.phi(s).max())
    # a different mass rescales by sqrt(m_true / m_given)
    back2 = read_modes_file(path, mass_per_length=4 * M25)
    np.testing.assert_allclose(back2.phi(s), 0.5 * back.phi(s), rtol=1e-12, atol=1e-18)


def test_file_track_coordinates_and_sorting(tmp_path):
    path = tmp_path / "abaqus.csv"
    x = np.linspace(100.0, 125.0, 51)
    s = x - 100.0
    rows = ["# exported from an FE program, shapes in mm", "x,second,first",
            "frequency_hz,15.8,3.95"]
    rows += [f"{xi},{2 * math.sin(2 * math.pi * si / 25)},{5 * math.sin(math.pi * si / 25)}"
             for xi, si in zip(x, s)]
    path.write_text("\n".join(rows) + "\n")
    modes = read_modes_file(path, mass_per_length=M25)
    np.testing.assert_allclose(modes.frequencies_hz, [3.95, 15.8])
    assert modes.length == pytest.approx(25.0) and modes.n_spans == 1
    a = math.sqrt(2 / (M25 * 25.0))
    # 51 samples of a sine (25 per half-wave): spline error ~1e-6 of the peak
    np.testing.assert_allclose(modes.phi(12.5), [a, 0.0], atol=1e-5 * a)


def _write(path, text):
    path.write_text(text)
    return path


GOOD_HEAD = "# mass_per_length_kg_m = 2840\nx_m,mode_1\nfrequency_hz,3.95\n"
GOOD_ROWS = "".join(f"{x},{math.sin(math.pi * x / 25)}\n" for x in np.linspace(0, 25, 6))


@pytest.mark.parametrize("text,pattern", [
    (GOOD_HEAD + "0,0\n12.5,1\n25,0\n", "3 sample rows"),
    (GOOD_HEAD + "0,0\n5,abc\n10,1\n15,1\n", "line 5: value 'abc' is not a number"),
    (GOOD_HEAD + GOOD_ROWS + "30,0,0\n", "line 10: 3 columns, the header has 2"),
    (GOOD_HEAD + GOOD_ROWS.replace("10.0,", "3.0,", 1), "line 6: x = 3 m does not increase"),
    (GOOD_HEAD.replace("3.95", "-1") + GOOD_ROWS, "line 3: frequency of mode_1 = -1 Hz"),
    (GOOD_HEAD.replace("3.95", "0") + GOOD_ROWS, "must be > 0"),
    (GOOD_HEAD.replace("3.95", "fast") + GOOD_ROWS, "frequency 'fast' is not a number"),
    ("# nothing\n", "no header"),
    ("x_m,mode_1\n" + GOOD_ROWS, "expected the row 'frequency_hz"),
    ("pos,mode_1\nfrequency_hz,3\n" + GOOD_ROWS, "expected the header"),
    (GOOD_HEAD.replace("2840", "heavy") + GOOD_ROWS, "line 1: mass_per_length_kg_m 'heavy'"),
    (GOOD_HEAD + GOOD_ROWS, None),                     # control: this one is fine
    ("# n_spans = 2\n" + GOOD_HEAD + GOOD_ROWS, "not zero at the support s = 12.5"),
    ("# n_spans = 4\n" + GOOD_HEAD + GOOD_ROWS, "n_spans = 4 is out of range"),
    ("# span_m = 20\n" + GOOD_HEAD + GOOD_ROWS, "does not match the sampled length"),
    (GOOD_HEAD.replace("mode_1", "mode_1,mode_2").replace("3.95", "3.95,9")
     + "".join(f"{x},{math.sin(math.pi * x / 25)},0\n" for x in np.linspace(0, 25, 6)),
     "mode mode_2 is zero everywhere"),
])
def test_malformed_files(tmp_path, text, pattern):
    path = _write(tmp_path / "bad_modes.csv", text)
    if pattern is None:
        assert read_modes_file(path).n_modes == 1
        return
    with pytest.raises(DataFileError) as exc:
        read_modes_file(path)
    msg = str(exc.value)
    assert "bad_modes.csv" in msg and pattern in msg and "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(DataFileError, match="nowhere.csv.*cannot be read"):
        read_modes_file(tmp_path / "nowhere.csv", mass_per_length=M25)


# ------------------------------------------------------------------ parameter checks

@pytest.mark.parametrize("call,name", [
    (lambda: simple_span_modes(25.0, -1.0, M25, 3), "EI"),
    (lambda: girder_modes(25.0, 2, 0.0, M25, 3), "EI"),
    (lambda: girder_modes(25.0, 4, EI25, M25, 3), "n_spans"),
    (lambda: continuous_span_modes(25.0, 0, EI25, M25, 3), "n_spans"),
    (lambda: simple_span_modes(25.0, EI25, M25, 0), "n_modes"),
    (lambda: girder_modes(25.0, 3, EI25, M25, 0), "n_modes"),
    (lambda: girder_modes(25.0, 2, EI25, M25, 2.5), "n_modes"),
    (lambda: simple_span_modes(-25.0, EI25, M25, 3), "span_m"),
    (lambda: simple_span_modes(25.0, EI25, 0.0, 3), "mass_per_length"),
    (lambda: continuous_span_modes(25.0, 2, EI25, M25, 50, elements_per_span=4), "n_modes"),
    (lambda: continuous_span_modes(25.0, 2, EI25, M25, 3, elements_per_span=0),
     "elements_per_span"),
    (lambda: simple_span_modes(25.0, EI25, M25, 3).truncated(4), "n_modes"),
    (lambda: read_modes_file("x.csv", mass_per_length=-1.0), "mass_per_length"),
    (lambda: read_modes_file("x.csv", n_spans=4), "n_spans"),
])
def test_bad_parameters(call, name):
    with pytest.raises(ParameterError) as exc:
        call()
    msg = str(exc.value)
    assert msg.startswith(name) and "\n" not in msg
