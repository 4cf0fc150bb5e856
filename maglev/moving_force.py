"""Moving constant forces on a girder: the reference ("foundation") solutions.

Two solutions of the same problem, a beam carrying constant downward forces that move at the
constant speed ``V`` and no vehicle dynamics:

* :func:`fryba_midspan_deflection`: Fryba's closed-form series for one force on one simply
  supported span (L. Fryba, *Vibration of solids and structures under moving loads*, 1972/1999,
  section 1.3), extended to the free vibration after the force has left.
* :func:`modal_moving_forces`: numerical integration of the modal equations of any
  :class:`~maglev.modes.ModeSet` under several forces, as the guideway model integrates them
  with the magnet forces; this is what a guideway FMU driven by prescribed constant forces must
  reproduce.

Displacements and forces are positive downward (docs/model.md §1).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from .errors import ParameterError, SimulationError, check_int, check_range
from .modes import ModeSet

__all__ = ["fryba_midspan_deflection", "modal_moving_forces", "moving_force_dmf",
           "speed_parameter"]


def speed_parameter(V, span_m, EI, mass_per_length) -> float:
    """Fryba's speed parameter ``alpha = omega / omega_1 = V / (2 f_1 L)`` [-].

    ``omega = pi V / L`` is the forcing frequency of the first mode and
    ``omega_1 = (pi / L)^2 sqrt(EI / m)`` its natural frequency. ``alpha = 1`` is the critical
    speed ``V = 2 f_1 L``.
    """
    V = check_range("V", V, 0.0, None, unit="m/s")
    L = check_range("span_m", span_m, 0.0, None, unit="m", lo_open=True)
    EI = check_range("EI", EI, 0.0, None, unit="N m^2", lo_open=True)
    m = check_range("mass_per_length", mass_per_length, 0.0, None, unit="kg/m", lo_open=True)
    omega1 = (math.pi / L) ** 2 * math.sqrt(EI / m)
    return (math.pi * V / L) / omega1


def _sdof_sine_from_rest(t, w_n, Omega, zeta):
    """Response ``h``, ``h'`` of ``h'' + 2 zeta w_n h' + w_n^2 h = sin(Omega t)`` from rest.

    All arguments broadcast; ``t >= 0``. The exactly resonant undamped case (the limit
    ``Omega -> w_n``) is handled separately because the general formula is 0/0 there.
    """
    t, w_n, Omega = np.broadcast_arrays(np.asarray(t, float), np.asarray(w_n, float),
                                        np.asarray(Omega, float))
    h = np.empty(t.shape)
    dh = np.empty(t.shape)
    a = w_n ** 2 - Omega ** 2
    b = 2.0 * zeta * w_n * Omega
    # below this relative detuning the undamped formula loses more digits to cancellation
    # than the resonance limit is away from the true value (both errors ~1e-8)
    res = (np.abs(a) <= 1e-8 * w_n ** 2) & (zeta == 0.0)
    gen = ~res
    if gen.any():
        tg, wg, Og, ag, bg = t[gen], w_n[gen], Omega[gen], a[gen], b[gen]
        den = ag ** 2 + bg ** 2
        sO, cO = np.sin(Og * tg), np.cos(Og * tg)
        hp = (ag * sO - bg * cO) / den
        dhp = Og * (ag * cO + bg * sO) / den
        wd = wg * math.sqrt(1.0 - zeta ** 2)
        c1 = bg / den                                       # h(0) = 0
        c2 = (zeta * wg * c1 - ag * Og / den) / wd           # h'(0) = 0
        e = np.exp(-zeta * wg * tg)
        sd, cd = np.sin(wd * tg), np.cos(wd * tg)
        h[gen] = hp + e * (c1 * cd + c2 * sd)
        dh[gen] = dhp + e * ((wd * c2 - zeta * wg * c1) * cd - (wd * c1 + zeta * wg * c2) * sd)
    if res.any():
        tr, wr = t[res], w_n[res]
        s, c = np.sin(wr * tr), np.cos(wr * tr)
        h[res] = (s / wr - tr * c) / (2.0 * wr)
        dh[res] = 0.5 * tr * s
    return h, dh


def fryba_midspan_deflection(t, P, V, span_m, EI, mass_per_length, damping_ratio=0.0,
                             n_terms=200, *, x=None) -> np.ndarray:
    """Deflection of a simple span under one constant force crossing it (Fryba's series).

    A constant downward force ``P`` enters the simply supported span at ``s = 0`` at ``t = 0``
    and moves at speed ``V``; the beam is at rest before. With ``omega = pi V / L``,
    ``omega_j = j^2 omega_1`` and the speed parameter ``alpha = omega / omega_1 = V/(2 f_1 L)``,
    the undamped solution while the force is on the span (``0 <= V t <= L``) is (Fryba 1.3)::

        w(x, t) = w0 sum_j sin(j pi x / L) / (j^2 (j^2 - alpha^2))
                          * [sin(j omega t) - (alpha / j) sin(omega_j t)],
        w0 = 2 P L^3 / (pi^4 EI)

    (Fryba writes ``w0 = (96/pi^4) P L^3 / (48 EI)``, the same). The constant follows from the
    modes ``phi_j = sqrt(2/(m L)) sin(j pi x / L)``: the modal force is
    ``P phi_j(V t) = P sqrt(2/(m L)) sin(j omega t)`` and ``2 P / (m L omega_1^2) = w0``. For
    ``alpha -> 0`` and the force at midspan, ``sum_(j odd) 1/j^4 = pi^4/96`` gives the static
    ``P L^3 / (48 EI)``.

    Damping: each term is the exact response from rest of the modal equation
    ``q_j'' + 2 zeta omega_j q_j' + omega_j^2 q_j = P phi_j(V t)``, i.e. the same modal damping
    ratio ``zeta`` in every mode, as in the guideway model. (Fryba's damped series uses one
    viscous coefficient ``omega_b`` for all modes, i.e. ``xi_j = omega_b / omega_j``; for the
    first mode, which dominates, the two agree with ``omega_b = zeta omega_1``.) The resonant
    undamped case ``alpha = j`` uses the limit of the series term.

    After the force has left (``t > L / V``) the series continues as the free (damped) vibration
    of each mode from its state at ``t = L / V``; for ``t < 0`` the deflection is 0.

    Parameters
    ----------
    t : float or array_like
        Times [s] after the force entered the span.
    P : float
        Force [N], positive downward.
    V : float
        Speed [m/s], > 0.
    span_m : float
        Span length L [m], > 0.
    EI : float
        Bending stiffness [N m^2], > 0.
    mass_per_length : float
        Mass per length m [kg/m], > 0.
    damping_ratio : float
        Modal damping ratio zeta, 0 <= zeta < 1.
    n_terms : int
        Number of series terms j = 1..n_terms (the terms fall off as j^-4).
    x : float, optional
        Evaluation point [m], 0..L; default midspan ``L/2``.

    Returns
    -------
    numpy.ndarray, same shape as ``t``
        Deflection [m], positive downward.
    """
    P = check_range("P", P, unit="N")
    V = check_range("V", V, 0.0, None, unit="m/s", lo_open=True)
    L = check_range("span_m", span_m, 0.0, None, unit="m", lo_open=True)
    EI = check_range("EI", EI, 0.0, None, unit="N m^2", lo_open=True)
    m = check_range("mass_per_length", mass_per_length, 0.0, None, unit="kg/m", lo_open=True)
    zeta = check_range("damping_ratio", damping_ratio, 0.0, 1.0, hi_open=True)
    n = check_int("n_terms", n_terms, 1, 100_000)
    x = 0.5 * L if x is None else check_range("x", x, 0.0, L, unit="m")
    t_arr = np.asarray(t, dtype=float)
    shape = t_arr.shape
    t1 = t_arr.reshape(-1)
    if not np.all(np.isfinite(t1)):
        raise ParameterError("t must be finite")

    j = np.arange(1, n + 1, dtype=float)
    omega1 = (math.pi / L) ** 2 * math.sqrt(EI / m)
    w_j = j ** 2 * omega1
    Om_j = j * (math.pi * V / L)
    T = L / V
    # amplitude of mode j at x per unit modal force response: phi_j(x) * P * sqrt(2/(m L))
    gain = (2.0 * P / (m * L)) * np.sin(j * math.pi * x / L)

    w = np.zeros(t1.shape)
    on = (t1 >= 0.0) & (t1 <= T)
    if on.any():
        h, _ = _sdof_sine_from_rest(t1[on, None], w_j[None, :], Om_j[None, :], zeta)
        w[on] = h @ gain
    after = t1 > T
    if after.any():
        h0, v0 = _sdof_sine_from_rest(T, w_j, Om_j, zeta)
        tau = (t1[after] - T)[:, None]
        wd = w_j * math.sqrt(1.0 - zeta ** 2)
        e = np.exp(-zeta * w_j * tau)
        h = e * (h0 * np.cos(wd * tau) + (v0 + zeta * w_j * h0) / wd * np.sin(wd * tau))
        w[after] = h @ gain
    return w.reshape(shape)


def modal_moving_forces(modes: ModeSet, forces, offsets, V, t, s_eval, damping_ratio=0.0,
                        x0=0.0, *, rtol=1e-9) -> np.ndarray:
    """Deflection of a girder under constant forces moving at speed V, by modal integration.

    Force ``k`` (``forces[k]`` [N], downward positive) is at the track position
    ``x_k(t) = offsets[k] + V t``; the girder begins at the track position ``x0``, so the force
    acts at the local coordinate ``s_k(t) = offsets[k] + V t - x0`` and only while
    ``0 <= s_k <= modes.length``. The modal equations::

        q_l'' + 2 zeta omega_l q_l' + omega_l^2 q_l = sum_k phi_l(s_k(t)) F_k

    are integrated with ``scipy.integrate.solve_ivp`` (DOP853) from rest at the time the first
    force enters the girder (or at ``t[0]`` if that is earlier): the forces roll on from the
    rigid lead-in. The integration is split at every time a force crosses a support (entry,
    exit, inner supports), where the modal forces have kinks, and ``max_step`` is 1/50 of the
    time to cross one span so that no step skips over a force.

    Tolerances: ``rtol`` and an absolute tolerance per state scaled to the response, i.e.
    ``rtol`` times the static deflection scale ``sum|F| max_l(max|phi_l|^2 / omega_l^2)``
    expressed in each modal coordinate (divided by ``max|phi_l|``; times ``omega_l`` for the
    rates), so that every mode is integrated to about the same absolute accuracy in metres.

    Parameters
    ----------
    modes : ModeSet
        Modes of the girder.
    forces, offsets : array_like, shape (n_forces,)
        Force magnitudes [N] and their track positions at ``t = 0`` [m].
    V : float
        Speed [m/s], > 0.
    t : array_like, shape (n_t,)
        Output times [s], non-decreasing.
    s_eval : float or array_like, shape (n_eval,)
        Local coordinates on the girder where the deflection is returned [m].
    damping_ratio : float
        Modal damping ratio zeta of every mode, 0 <= zeta < 1.
    x0 : float
        Track position of the girder start [m].
    rtol : float
        Relative tolerance of the integrator.

    Returns
    -------
    numpy.ndarray, shape (n_t, n_eval)
        Deflection ``w(s_eval, t)`` [m], positive downward.
    """
    F = np.atleast_1d(np.asarray(forces, dtype=float))
    off = np.atleast_1d(np.asarray(offsets, dtype=float))
    if F.ndim != 1 or off.shape != F.shape:
        raise ParameterError(f"forces and offsets must be 1-d of equal length, got shapes "
                             f"{F.shape} and {off.shape}")
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(off))):
        raise ParameterError("forces and offsets must be finite")
    V = check_range("V", V, 0.0, None, unit="m/s", lo_open=True)
    zeta = check_range("damping_ratio", damping_ratio, 0.0, 1.0, hi_open=True)
    x0 = check_range("x0", x0, unit="m")
    rtol = check_range("rtol", rtol, 1e-13, 1e-3)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0.0):
        raise ParameterError("t must be a non-empty 1-d array of finite, non-decreasing times")
    s_eval = np.atleast_1d(np.asarray(s_eval, dtype=float))
    if s_eval.ndim != 1:
        raise ParameterError(f"s_eval must be a scalar or 1-d array, got shape {s_eval.shape}")

    n = modes.n_modes
    omega = modes.omega
    Phi_eval = modes.phi(s_eval)                                 # (n_eval, n)
    out = np.zeros((t.size, s_eval.size))

    s0 = off - x0                                                # local positions at t = 0
    L = modes.length
    t_in = -s0 / V
    t_start = min(t[0], float(t_in.min()))
    t_end = t[-1]
    if t_end <= t_start or not np.any(F):
        return out

    # kinks of the modal forces: every force crossing every support
    supports = modes.support_positions()
    kinks = ((supports[None, :] - s0[:, None]) / V).ravel()
    bounds = np.unique(np.concatenate([[t_start, t_end],
                                       kinks[(kinks > t_start) & (kinks < t_end)]]))

    grid = np.linspace(0.0, L, 401)
    phi_max = np.abs(modes.phi(grid)).max(axis=0)
    phi_max = np.where(phi_max > 0.0, phi_max, 1.0)
    w_scale = np.abs(F).sum() * np.max(phi_max ** 2 / omega ** 2)
    atol_q = rtol * w_scale / phi_max
    atol = np.concatenate([atol_q, atol_q * omega])
    max_step = modes.span_m / V / 50.0

    om2 = omega ** 2
    c2 = 2.0 * zeta * omega

    def rhs(tt, y):
        q = y[:n]
        v = y[n:]
        f = modes.phi(s0 + V * tt).T @ F
        return np.concatenate([v, f - c2 * v - om2 * q])

    y = np.zeros(2 * n)
    for a, b in zip(bounds[:-1], bounds[1:]):
        sel = np.nonzero((t > a) & (t <= b))[0]
        te = t[sel]
        if te.size == 0 or te[-1] < b:
            te = np.append(te, b)
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", t_eval=te, rtol=rtol, atol=atol,
                        max_step=max_step)
        if not sol.success:
            raise SimulationError(f"modal_moving_forces: integration failed at t = {a:g} s: "
                               f"{sol.message}")
        out[sel] = (Phi_eval @ sol.y[:n, :sel.size]).T
        y = sol.y[:, -1]
    return out


def moving_force_dmf(line, offsets, forces, V, *, dt=None, rtol=1e-7) -> float:
    """DMF of one girder of ``line`` under the train's constant forces, without the vehicle.

    The same definition as the runs' DMF (:func:`maglev.metrics.dmf`): for each span of the
    girder the largest |dynamic midspan deflection| over the largest |static midspan
    deflection| under the same forces crawling across, with the same modes; the girder's DMF
    is its largest span's. The forces ``forces[k]`` [N] at ``offsets[k]`` [m] (behind the
    front force, <= 0) move at ``V`` [m/s] onto the girder from rest and across it, and the
    girder vibrates freely for 2 s after the last force has left (:func:`modal_moving_forces`).
    All girders of a line are identical and start from rest, so one girder stands for all.

    What a coupled run's DMF would be if the magnets were constant forces: the difference
    between the two is the vehicle's (and the roughness's) part of the girder's dynamic
    increment, the rest is the girder's own moving-load response (speed parameter
    :func:`speed_parameter`).

    Parameters
    ----------
    line : maglev.guideway.GuidewayLine
        The line (not rigid).
    offsets, forces : array_like, shape (n_forces,)
        Force positions behind the front one [m] and magnitudes [N], downward positive.
    V : float
        Speed [m/s], > 0.
    dt : float, optional
        Output step [s] (default: the time to travel 0.1 m, at most 2 ms).
    rtol : float
        Relative tolerance of the modal integration.

    Returns
    -------
    float
        The DMF [-].
    """
    if line.rigid:
        raise ParameterError("moving_force_dmf: the line is rigid (no girder modes)")
    V = check_range("V", V, 0.0, None, unit="m/s", lo_open=True)
    off = np.atleast_1d(np.asarray(offsets, dtype=float))
    F = np.atleast_1d(np.asarray(forces, dtype=float))
    off = off - off.max()
    modes = line.modes
    train = -off.min()
    dt = min(0.1 / V, 2e-3) if dt is None else check_range("dt", dt, 0.0, None, unit="s",
                                                          lo_open=True)
    t = np.arange(0.0, (modes.length + train) / V + 2.0, dt)
    span = line.girder_length / line.n_spans
    mids = (np.arange(line.n_spans) + 0.5) * span
    w = modal_moving_forces(modes, F, off, V, t, mids, line.damping_ratio, rtol=rtol)
    x_front = np.arange(0.0, modes.length + train + 0.01, 0.02)
    static = line.static_midspan_envelope(off, F, x_front)[:line.n_spans]
    return float((np.abs(w).max(axis=0) / static).max())
