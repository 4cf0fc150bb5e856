"""Ride comfort (maglev.comfort): the ISO 2631-1 Wk weighting against the standard's table,
weighted r.m.s., VDV and Sperling's Wz of pure sinusoids against their closed forms, the floor
accelerations from heave and pitch, and the summary keys of a run."""

import math

import numpy as np
import pytest

from maglev import comfort
from maglev.results import RunResult

#: ISO 2631-1:1997, Table 3 (principal frequency weightings), column Wk (factor x 1000) at the
#: one-third-octave band centres 0.5-80 Hz
ISO_TABLE3_WK = {
    0.5: 418, 0.63: 459, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531, 2.5: 631,
    3.15: 804, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768,
    20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186, 80.0: 132,
}


def test_wk_matches_iso_table():
    """|H(f)| of the Annex A filter against Table 3 at every centre 0.5-80 Hz: within 2 %
    (the issue's bound; the table rounds to three digits, i.e. 0.4 % at 80 Hz; measured at
    most 0.3 %). A wrong f6 (f5 = f6, a flat upward step) misses by 30 % at 5 Hz."""
    f = np.array(list(ISO_TABLE3_WK))
    ref = np.array(list(ISO_TABLE3_WK.values())) / 1000.0
    got = np.abs(comfort.wk_response(f))
    np.testing.assert_allclose(got, ref, rtol=0.02)
    assert np.max(np.abs(got / ref - 1.0)) < 0.005


def sine(amp, f, dt, T):
    t = np.arange(int(round(T / dt))) * dt
    return amp * np.sin(2 * math.pi * f * t)


@pytest.mark.parametrize("f,dt", [(1.0, 0.001), (5.0, 0.006), (20.0, 0.001)])
def test_weighted_rms_and_vdv_of_a_sinusoid(f, dt):
    """a sin(2 pi f t) gives a_w,rms = |Wk(f)| a / sqrt(2) and VDV = |Wk(f)| a (3T/8)^(1/4)
    (int sin^4 = 3T/8) in steady state. The record starts at rest, so the filter's onset
    transient (the 0.4 Hz high pass: e^-1.8 t) is cut off by judging the last 50 s of 60 s;
    0.5 % bounds the leftover of the transient. At dt = 6 ms (the co-simulation's record) the
    frequency-domain filter has no warping."""
    a, T = 0.7, 60.0
    x = sine(a, f, dt, T)
    aw = comfort.wk_filter(x, dt)
    keep = slice(int(round(10.0 / dt)), None)
    W = abs(comfort.wk_response(f))
    rms = np.sqrt(np.mean(aw[keep] ** 2))
    assert rms == pytest.approx(W * a / math.sqrt(2), rel=5e-3)
    vdv = (np.sum(aw[keep] ** 4) * dt) ** 0.25
    assert vdv == pytest.approx(W * a * (3 * 50.0 / 8) ** 0.25, rel=5e-3)
    # the whole-record functions agree with the filter's output
    assert comfort.weighted_rms(x, dt) == pytest.approx(np.sqrt(np.mean(aw ** 2)), rel=1e-12)
    assert comfort.vdv(x, dt) == pytest.approx((np.sum(aw ** 4) * dt) ** 0.25, rel=1e-12)


def test_sperling_of_sinusoids():
    """One sinusoid filling the record with whole periods is one Fourier line: Wz =
    0.896 (a^3 B(f) / f)^(1/10), a in cm/s^2 (to rounding: 1e-9). Two lines combine as
    (Wz_1^10 + Wz_2^10)^(1/10); a line outside 0.5-30 Hz does not count."""
    dt, T = 0.002, 20.0
    a1, f1, a2, f2 = 0.3, 4.0, 0.5, 1.5
    wz = lambda a, f: 0.896 * ((100 * a) ** 3 * comfort.sperling_weight(f) / f) ** 0.1
    assert comfort.sperling_wz(sine(a1, f1, dt, T), dt) == pytest.approx(wz(a1, f1), rel=1e-9)
    both = sine(a1, f1, dt, T) + sine(a2, f2, dt, T) + sine(1.0, 40.0, dt, T)
    assert comfort.sperling_wz(both, dt) == pytest.approx(
        (wz(a1, f1) ** 10 + wz(a2, f2) ** 10) ** 0.1, rel=1e-9)
    # B(f): the vertical weighting's closed form at one point, written out (f = 5 Hz)
    B5 = 0.588 * math.sqrt((1.911 * 25 + 6.25 ** 2) / ((1 - 0.277 * 25) ** 2
                                                       + (1.563 * 5 - 0.0368 * 125) ** 2))
    assert comfort.sperling_weight(5.0) == pytest.approx(B5, rel=1e-12)
    # a displacement amplitude z [cm] gives Sperling's original 2.7 (z^3 f^5 B)^(1/10)
    z_cm = 100 * a1 / (2 * math.pi * f1) ** 2
    assert wz(a1, f1) == pytest.approx(2.7 * (z_cm ** 3 * f1 ** 5 * comfort.sperling_weight(f1)) ** 0.1,
                                       rel=2e-3)    # 0.896 is 2.7 (2 pi)^(-6/10) to 3 digits


def _result(heave_accel, pitch_accel, dt):
    n, nc = heave_accel.shape
    z = np.zeros
    return RunResult(time=np.arange(n) * dt, x_front=z(n), heave=z((n, nc)), pitch=z((n, nc)),
                     heave_accel=heave_accel, airgap=z((n, 3 * nc)), airgap_rate=z((n, 3 * nc)),
                     current=z((n, 3 * nc)), voltage=z((n, 3 * nc)), force=z((n, 3 * nc)),
                     midspan=z((n, 1)), pitch_accel=pitch_accel)


def test_floor_positions_from_heave_and_pitch():
    """Pure pitch theta'' = b sin(w t) moves the floor by -a_j theta'' (nose-up pitch lifts the
    front, displacements positive downward): the centre feels nothing, front and rear the same
    amplitude 3.6 b; the maxima are the largest over cars and positions."""
    dt, T = 0.002, 20.0
    b = 0.05
    th = sine(b, 2.0, dt, T)[:, None]
    hv = np.hstack([np.zeros_like(th), sine(0.2, 2.0, dt, T)[:, None]])    # car 2 also heaves
    res = _result(hv, np.hstack([th, th]), dt)
    rc = comfort.ride_comfort(res, (3.6, 0.0, -3.6))
    car1, car2 = rc["ride_comfort"]
    assert car1["centre"]["awk_rms_m_s2"] < 1e-12
    W = abs(comfort.wk_response(2.0))
    # whole record, onset transient included: 1 % (measured 0.3 %)
    assert car1["front"]["awk_rms_m_s2"] == pytest.approx(W * 3.6 * b / math.sqrt(2), rel=1e-2)
    assert car1["rear"]["awk_rms_m_s2"] == pytest.approx(car1["front"]["awk_rms_m_s2"], rel=1e-12)
    # car 2: heave 0.2 in phase with the pitch term -3.6 b = -0.18 at the front, so 0.02 there
    # and 0.38 at the rear
    assert car2["rear"]["awk_rms_m_s2"] / car2["front"]["awk_rms_m_s2"] == pytest.approx(19.0, rel=1e-9)
    assert rc["ride_awk_rms_max_m_s2"] == car2["rear"]["awk_rms_m_s2"]
    assert rc["ride_sperling_wz_max"] == max(p["sperling_wz"] for c in (car1, car2) for p in c.values())
    assert rc["ride_vdv_max_m_s1_75"] == car2["rear"]["vdv_m_s1_75"]
    # no pitch acceleration recorded: no comfort figures
    res.pitch_accel = None
    assert comfort.ride_comfort(res, (3.6, 0.0, -3.6)) is None


def test_summary_has_ride_comfort_of_reference_and_cosim(reference_cache):
    """``summarize`` gives the comfort keys for the reference and for the co-simulation (in
    process: the same components as the FMUs) of the baseline, and the two agree: the
    weighted r.m.s. and VDV within 1 %, Wz within 0.5 % (the co-simulation's 6 ms record
    against the reference's 1 ms one). The baseline's reference is the session's shared one
    (tests/test_master.py solves it anyway), so this test adds about 2 s to the suite."""
    from maglev.metrics import summarize
    from orchestrator.cosim.run import cosimulate

    sc, ref = reference_cache()
    cos, _, _ = cosimulate(sc, in_process=True, method="gauss-seidel")  # its fixed 6 ms
    a, b = summarize(sc, ref, 0.0), summarize(sc, cos, 0.0)
    for s in (a, b):
        assert set(s["ride_comfort"][0]) == {"front", "centre", "rear"}
        assert set(s["ride_comfort"][0]["front"]) == {"awk_rms_m_s2", "vdv_m_s1_75", "sperling_wz"}
        assert s["ride_awk_rms_max_m_s2"] > 0.0
    assert b["ride_awk_rms_max_m_s2"] == pytest.approx(a["ride_awk_rms_max_m_s2"], rel=1e-2)
    assert b["ride_vdv_max_m_s1_75"] == pytest.approx(a["ride_vdv_max_m_s1_75"], rel=1e-2)
    assert b["ride_sperling_wz_max"] == pytest.approx(a["ride_sperling_wz_max"], rel=5e-3)
