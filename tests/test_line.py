"""The long line: girders that no magnet is on are advanced exactly, not stepped.

The guideway component steps only the girders some port is on and keeps the others in exact
free vibration (``maglev.components.guideway``); the monolithic reference integrates only the
girders under the train (``maglev.reference``). These tests check that nothing of the result
depends on that: a lazily advanced girder against the same girder stepped at every step, a
restored state against the run it was saved from, a long line against a short one where the
train crosses the same girders, and the reference against the co-simulation on a long line.
"""

import numpy as np
import pytest

from maglev import config, scenario
from maglev.components import MAX_SPANS, GuidewayComponent
from maglev.errors import ConfigError, ParameterError
from maglev.metrics import dmf

from guideway_replay import replay_twice

V = 30.0
H = 1e-3


def _guideway(**kw):
    p = dict(girders=3, roughness_level="normal", speed=V, roughness_start=-50.0,
             roughness_end=400.0, fade_in_length=5.0, damping_ratio=0.05)
    p.update(kw)
    return GuidewayComponent(p)


def _inputs(t, x_front):
    """Three magnets (80 kN, varying) from ``x_front`` backwards, the other ports unused."""
    F = 8e4 * (1.0 + 0.2 * np.sin(9.0 * t + np.arange(3)))
    Fr = 8e4 * 1.8 * np.cos(9.0 * t + np.arange(3))
    u = np.zeros(36)
    u[24:36] = -1e6
    u[0:3], u[12:15], u[24:27] = F, Fr, x_front - np.array([0.0, 2.4, 4.8])
    return u


def test_free_girder_equals_the_stepped_one():
    """Girder 1 loaded for 1 s, then 6 s of free vibration (a rebase of the free amplitudes
    among them) while the magnets cross girders 2 and 3: its modal state, midspan and the
    surface under a port set on it again equal those of a twin in which a port without
    force kept it stepped at every step (to 1e-11 of the peak: the stepped twin's rounding
    over 6000 steps)."""
    lazy, stepped = _guideway(), _guideway()
    assert 0.0 < lazy._rebase_dt < 6.0            # the free amplitudes are rebased on the way
    n = 7000
    a = np.empty((n, 24 + 3))
    b = np.empty((n, 24 + 3))
    for k in range(n):
        t = k * H
        xf = 5.0 + V * t
        for g, out, park in ((lazy, a, False), (stepped, b, True)):
            u = _inputs(t, xf)
            if park:
                u[27] = 12.5                      # on girder 1 at the start and end of each step
            g.set_inputs(u)
            out[k] = g.output_vector()[:27]
            g.do_step(t, H)
    assert 0 not in lazy._act and 0 in stepped._act and lazy._T_ref > 0.0
    peak = np.abs(b[:, 24]).max()
    free = np.abs(b[1500:, 24]).max()
    assert free > 0.05 * peak                      # girder 1 does vibrate freely
    np.testing.assert_allclose(a[:, 24:27], b[:, 24:27], rtol=0, atol=1e-11 * peak)
    np.testing.assert_allclose(a[:, 0:3], b[:, 0:3], rtol=0, atol=1e-11 * np.abs(b[:, 0:3]).max())
    np.testing.assert_allclose(lazy.q, stepped.q, rtol=0, atol=1e-11 * np.abs(stepped.q).max())
    np.testing.assert_allclose(lazy.qd, stepped.qd, rtol=0, atol=1e-11 * np.abs(stepped.qd).max())
    # a port set on the free girder (not stepped there yet) sees its exact surface
    for g in (lazy, stepped):
        g.set_input("position_5", 7.0)
    assert lazy.output("surface_5") != 0.0
    np.testing.assert_allclose(lazy.output("surface_5"), stepped.output("surface_5"),
                               rtol=0, atol=1e-11 * peak)
    np.testing.assert_allclose(lazy.output("surface_rate_5"), stepped.output("surface_rate_5"),
                               rtol=0, atol=1e-11 * np.abs(b[:, 12:15]).max())


def test_restore_reproduces_the_following_steps_bit_for_bit():
    """States saved on a girder, just before a crossing, and with free girders behind (before
    a rebase), then a damping change: the steps after a restore repeat exactly."""
    g = _guideway(girders=8)
    for k in range(600):
        g.set_inputs(_inputs(g.t, 20.0 + V * g.t))
        g.do_step(g.t, H)
    for n_more in (0, 37, 180):
        for k in range(n_more):
            g.set_inputs(_inputs(g.t, 20.0 + V * g.t))
            g.do_step(g.t, H)
        s = g.get_state()
        runs = replay_twice(g, s, 1500, H, lambda t: _inputs(t, 20.0 + V * t), change_at=700)
        assert np.abs(runs[0][:, 24:32]).max() > 0.0
        np.testing.assert_array_equal(runs[0], runs[1])
        g.set_state(s)
        g.set_parameter("damping_ratio", 0.05)


def test_damping_change_keeps_the_free_girders_state():
    """A new damping ratio re-encodes the free girders: their (q, q') at that instant stay."""
    g = _guideway(girders=4)
    for k in range(2500):
        g.set_inputs(_inputs(g.t, 5.0 + V * g.t))
        g.do_step(g.t, H)
    assert g._lohi[1] > g._lohi[0]
    q, qd = g.q, g.qd
    g.set_parameter("damping_ratio", 0.003)
    np.testing.assert_allclose(g.q, q, rtol=0, atol=1e-14 * np.abs(q).max())
    np.testing.assert_allclose(g.qd, qd, rtol=0, atol=1e-14 * np.abs(qd).max())


def test_long_line_limits():
    """500 simple spans are allowed, more spans than the FMU's midspan outputs are refused in
    one line naming the keys."""
    cfg = config.load(None, ["guideway.girders=500"])
    assert cfg["guideway"]["girders"] == 500 and MAX_SPANS >= 500
    with pytest.raises(ConfigError, match=r"guideway.girders \* guideway.spans_per_girder = "
                                          r"201 \* 3 = 603 spans exceeds 600"):
        config.load(None, ["guideway.girders=201", "guideway.spans_per_girder=3"])
    with pytest.raises(ParameterError, match=r"guideway.girders = 501 is out of range; "
                                             r"allowed \[1, 500\]"):
        config.load(None, ["guideway.girders=501"])
    g = GuidewayComponent(girders=500, roughness_level="none", roughness_end=12600.0)
    assert g.output_vector().size == 24 + MAX_SPANS and g.line.n_q == 500 * 6


def _fixed_run(sets, fmus, t_end, h=0.004):
    """A gauss-seidel run at ``h`` of the FMUs to ``t_end`` [s] (the line may go on)."""
    from orchestrator.cosim.master import make_master
    from orchestrator.cosim.run import method_options
    from orchestrator.cosim.system import CosimSystem

    cfg = config.load(None, sets)
    sc = scenario.build(cfg)
    system = CosimSystem(sc, fmus)
    try:
        m = make_master("gauss-seidel", system, h, **method_options("gauss-seidel", cfg["cosim"]))
        res = m.run(sc.t_end if t_end is None else t_end)
    finally:
        system.terminate()
    assert res.status == "ok", res.message
    return sc, res


def test_long_line_repeats_the_short_one_on_its_girders(fmus, tmp_path):
    """The train (one car) crosses the first girders of a 200-girder line as it crosses the 6
    of the short line (the same roughness, from one file covering both): up to the instant its
    front leaves girder 6 every gap is the same, and the midspans of girders 1-5 (which the
    car has left by then: their free vibration does not depend on what follows) and their
    DMF are the same over the whole short run (to 1e-9 of the peaks: the order of a sum)."""
    base = ["train.cars=1", "roughness.level=file"]
    sc200 = scenario.build(config.load(None, ["guideway.girders=200", "train.cars=1"]))
    x = np.linspace(sc200.roughness.x0, sc200.roughness.x_end, 20000)
    f = tmp_path / "rough.csv"
    f.write_text("x_m,z_m\n" + "\n".join(f"{a!r},{b!r}" for a, b in zip(x.tolist(), sc200.roughness.z(x).tolist())))
    rough = f'roughness.file="{f}"'
    sc6, short = _fixed_run(base + [rough, "guideway.girders=6"], fmus, None)
    _, long = _fixed_run(base + [rough, "guideway.girders=200"], fmus, sc6.t_end)
    n = short.time.size
    assert long.time.size == n and long.midspan.shape[1] == 200
    np.testing.assert_array_equal(long.time, short.time)
    on6 = short.x_front < 150.0
    assert on6.sum() > 0.8 * n
    np.testing.assert_allclose(long.gap[on6], short.gap[on6], rtol=0,
                               atol=1e-9 * np.abs(short.gap).max())
    peak = np.abs(short.midspan).max()
    np.testing.assert_allclose(long.midspan[:, :5], short.midspan[:, :5], rtol=0, atol=1e-9 * peak)
    assert np.all(long.midspan[long.x_front < 150.0 - 1e-9, 6:] == 0.0)    # girders 7..: at rest
    d6 = dmf(sc6, short)
    env = sc6.static_envelope()
    d200 = np.abs(long.midspan[:, :5]).max(axis=0) / env[:5]
    np.testing.assert_allclose(d200, d6[:5], rtol=1e-9)
    assert np.all(d6 > 1.0)


def test_reference_on_a_long_line_against_the_cosimulation(fmus):
    """24 girders of 12.5 m (more than the former limit of 20), one car: the reference,
    integrating only the girders under the car, and the co-simulation at its defaults agree
    within the acceptance bounds (max gap 0.5 %, DMF of every girder 0.2 %)."""
    from maglev.metrics import max_gap
    from maglev.reference import solve_reference
    from orchestrator.cosim.run import cosimulate

    sets = ["guideway.girders=24", "guideway.span_m=12.5", "train.cars=1", "guideway.lead_in_m=20"]
    sc = scenario.build(config.load(None, sets))
    ref = solve_reference(sc)
    res, _, _ = cosimulate(sc, fmus=fmus)
    assert ref.status == "ok" and res.status == "ok", (ref.message, res.message)
    g_ref, g_cos = max_gap(sc, ref), max_gap(sc, res)
    d_ref, d_cos = dmf(sc, ref), dmf(sc, res)
    print(f"\nmax gap {1e3 * g_ref:.4f} / {1e3 * g_cos:.4f} mm ({g_cos / g_ref - 1:+.3%}), DMF "
          f"error max {np.abs(d_cos / d_ref - 1).max():.3%}, reference {ref.info['wall_time_s']:.1f} s")
    assert abs(g_cos / g_ref - 1.0) < 0.005
    np.testing.assert_allclose(d_cos, d_ref, rtol=0.002)
    assert np.all(d_ref > 1.0) and ref.midspan.shape[1] == 24


def test_reference_windows_and_free_vibration():
    """The reference's pieces: the windows tile [0, t_end] and hold exactly the girders some
    magnet is on (checked at 2000 instants); the free vibration is the exponential of the
    modes' 2x2 blocks (scipy's expm) to rounding, over 0.1 ms (1e-12) and over 50 s (1e-10:
    expm's squarings of a phase of up to 44 000 rad)."""
    from scipy.linalg import expm

    from maglev.reference import free_vibration, girder_windows

    sc = scenario.build(config.load(None, ["guideway.girders=9", "train.cars=3"]))
    win = girder_windows(sc, sc.t_end)
    assert win[0][0] == 0.0 and win[-1][1] == sc.t_end
    assert all(a[1] == b[0] for a, b in zip(win[:-1], win[1:]))
    L = sc.line.girder_length
    for t in np.random.default_rng(2).uniform(0.0, sc.t_end, 2000):
        t0, t1, g0, k = next(w for w in win if w[0] <= t < w[1])
        g = np.floor(sc.positions(t) / L)
        g = g[(g >= 0) & (g < 9)]
        assert set(g.astype(int).tolist()) <= set(range(g0, g0 + k))
        assert (k == 0) == (g.size == 0) and (not k or {g0, g0 + k - 1} <= set(g.tolist()))
    w = np.asarray(sc.line.modes.omega)
    zeta = 0.02
    rng = np.random.default_rng(5)
    q, qd = rng.normal(size=(3, w.size)), 50.0 * rng.normal(size=(3, w.size))
    for dt, tol in ((1e-4, 1e-12), (50.0, 1e-10)):
        q1, qd1 = free_vibration(q, qd, w, zeta, np.full(3, dt))
        for l in range(w.size):
            E = expm(np.array([[0.0, 1.0], [-w[l] ** 2, -2 * zeta * w[l]]]) * dt)
            want = E @ np.vstack([q[:, l], qd[:, l]])
            scale = np.exp(-zeta * w[l] * dt) * (np.abs(q[:, l]).max() + np.abs(qd[:, l]).max() / w[l])
            np.testing.assert_allclose(q1[:, l], want[0], rtol=0, atol=tol * scale + 1e-300)
            np.testing.assert_allclose(qd1[:, l], want[1], rtol=0, atol=tol * scale * w[l] + 1e-300)
