"""Stability margins of the levitation loop: one car on rigid track with its controller.

The loop is broken at the plant input of one magnet: the voltage increment ``dv_j`` that the
controller commands to magnet j is cut, the other two magnets stay under control, and the
loop transfer function is the one from a voltage injected into coil j to the controller's
command for that coil, with the sign of negative feedback::

    L_j(s) = -T_j(s),   closed loop: 1 + k L_j(s) = 0 at the loop gain k (k = 1 nominal)

The magnet is open-loop unstable (a real pole near +17 rad/s), so the closed loop is stable
only in a band of loop gains k_lo < 1 < k_hi (Nyquist: L_j must encircle -1 once
counter-clockwise per unstable pole), and there are two gain margins:

``gain_margin_db``
    20 log10(k_hi): how much the loop gain of one magnet may grow before the loop goes
    unstable (null when no phase crossover limits it);
``gain_reduction_margin_db``
    -20 log10(k_lo) >= 0: how much it may shrink (a weaker magnet, a lower current gain);
``phase_margin_deg``
    the smallest phase lag at a gain crossover (|L_j(j w)| = 1) that makes the loop
    marginally stable.

Each is the worst of the three magnets'. The crossings are bracketed on the loop's
frequency response over a dense grid and refined by bisection on the exact response (plus the
crossing at w = 0 of a loop that diverges when its gain drops); the closed loop at k = 1 is
checked stable first (margins of an unstable loop are meaningless: all null then).
"""

from __future__ import annotations

import math

import numpy as np

from .lqg import LinearController
from ..parameters import VehicleParams
from ..vehicle import CarModel

#: frequency grid of the loop response [rad/s]: 1e-3 .. 1e4 rad/s, far beyond the loops'
#: crossovers (0.1-100 rad/s); a crossing is bracketed between two points and then refined on
#: the exact response
OMEGA = np.logspace(-3, 4, 1000)


def open_loop(car: VehicleParams | CarModel, ctrl: LinearController, j: int):
    """State-space matrices ``(A, B, C)`` of ``T_j``: the car (rigid track) and the controller
    with the loop of magnet ``j`` (0-based) open, from a voltage injected into coil j [V] to
    the controller's command dv_j [V]."""
    p = car if isinstance(car, CarModel) else CarModel.of(car)
    A, Bv = p.A, p.Bv
    Cy = np.vstack([p.Cz, p.Czd, p.Ci])             # y = [dz, dz', di] on rigid track
    S = np.eye(3)
    S[j, j] = 0.0                                   # the other two loops stay closed
    Ac, Bc, Cc, Dc = ctrl.Ac, ctrl.Bc, ctrl.Cc, ctrl.Dc
    M = np.block([[A + Bv @ S @ Dc @ Cy, Bv @ S @ Cc], [Bc @ Cy, Ac]])
    B = np.concatenate([Bv[:, j], np.zeros(Ac.shape[0])])[:, None]
    C = np.hstack([Dc[j] @ Cy, Cc[j]])[None, :]
    return M, B, C


def closed_loop_matrix(car, ctrl: LinearController, gains=(1.0, 1.0, 1.0)) -> np.ndarray:
    """Matrix of the car with ``ctrl`` on rigid track, the command of magnet j scaled by
    ``gains[j]`` (for the gain margins)."""
    p = car if isinstance(car, CarModel) else CarModel.of(car)
    Cy = np.vstack([p.Cz, p.Czd, p.Ci])
    K = np.diag(gains)
    return np.block([[p.A + p.Bv @ K @ ctrl.Dc @ Cy, p.Bv @ K @ ctrl.Cc],
                     [ctrl.Bc @ Cy, ctrl.Ac]])


def is_stable(car, ctrl: LinearController, gains=(1.0, 1.0, 1.0)) -> bool:
    """True if every closed-loop pole lies in the open left half plane."""
    return bool(np.linalg.eigvals(closed_loop_matrix(car, ctrl, gains)).real.max() < 0.0)


def loop_margins(car, ctrl: LinearController, j: int) -> dict:
    """Margins of the loop of magnet ``j`` (0-based): ``{"k_lo", "k_hi", "phase_margin_deg",
    "gain_crossover_rad_s"}``; ``k_hi`` is inf when no phase crossover limits the gain.

    The crossings are bracketed on the grid :data:`OMEGA` and refined by bisection in log w on
    the exact response (one eigendecomposition of the loop), to 1e-10 in log w: the same
    crossings as python-control's ``stability_margins`` on the sampled response, without its
    spline evaluations (0.2 s a loop, which every run's summary would pay).
    """
    A, B, C = open_loop(car, ctrl, j)
    L = _response(A, B, C)
    w = OMEGA
    Lw = L(w)
    # phase crossovers (L real and negative) and gain crossovers (|L| = 1)
    gm = [1.0 / abs(L(x).real) for x in _roots(lambda x: L(x).imag, w, Lw.imag)
          if L(x).real < 0.0]
    wgc = _roots(lambda x: np.abs(L(x)) - 1.0, w, np.abs(Lw) - 1.0)
    pm = [(math.degrees(np.angle(L(x))) + 180.0 + 180.0) % 360.0 - 180.0 for x in wgc]
    gm = np.asarray(gm, dtype=float)
    # a divergence (a real pole through s = 0) is a phase crossover at w = 0, below the grid
    L0 = complex(-(C @ np.linalg.solve(-A, B))[0, 0]) if _regular(A) else None
    if L0 is not None and abs(L0.imag) <= 1e-9 * abs(L0) and L0.real < 0.0:
        gm = np.append(gm, 1.0 / abs(L0))
    up, down = gm[gm > 1.0], gm[gm < 1.0]
    k = int(np.argmin(np.abs(pm))) if pm else None
    return {"k_lo": float(down.max()) if down.size else 0.0,
            "k_hi": float(up.min()) if up.size else math.inf,
            "phase_margin_deg": float(abs(pm[k])) if k is not None else math.inf,
            "gain_crossover_rad_s": float(wgc[k]) if k is not None else math.nan}


def _response(A, B, C):
    """``w -> L(j w)`` (scalar or array) through one eigendecomposition of A."""
    lam, V = np.linalg.eig(A)
    cvwb = (C @ V)[0] * np.linalg.solve(V, B)[:, 0]

    def L(w):
        w = np.asarray(w, dtype=float)
        return -(cvwb[:, None] / (1j * np.atleast_1d(w)[None, :] - lam[:, None])).sum(axis=0) \
            if w.ndim else complex(-(cvwb / (1j * w - lam)).sum())
    return L


def _roots(f, w, fw, tol=1e-10) -> list:
    """Zeros of the real function ``f`` of w [rad/s] between the grid points ``w`` where its
    samples ``fw`` change sign, by bisection in log w."""
    out = []
    for i in np.flatnonzero(np.sign(fw[:-1]) * np.sign(fw[1:]) < 0):
        a, b, fa = math.log(w[i]), math.log(w[i + 1]), fw[i]
        while b - a > tol:
            m = 0.5 * (a + b)
            fm = f(math.exp(m))
            if np.sign(fm) == np.sign(fa):
                a, fa = m, fm
            else:
                b = m
        out.append(math.exp(0.5 * (a + b)))
    return out


def frequency_response(A, B, C, omega) -> np.ndarray:
    """``L(j w) = -C (j w I - A)^-1 B`` of a single-input single-output loop on the grid
    ``omega`` [rad/s], through one eigendecomposition of A (the loop's modes are distinct:
    the car's and the controller's poles), instead of one solve per frequency."""
    lam, V = np.linalg.eig(A)
    cv = (C @ V)[0]
    wb = np.linalg.solve(V, B)[:, 0]
    return -(cv * wb) @ (1.0 / (1j * np.asarray(omega)[None, :] - lam[:, None]))


def _regular(A) -> bool:
    return np.linalg.cond(A) < 1e12


def stability_margins(car, ctrl: LinearController | None) -> dict | None:
    """The ``stability_margins`` entry of ``summary.json``: the worst of the three magnets'
    ``gain_margin_db``, ``gain_reduction_margin_db`` and ``phase_margin_deg`` (see the
    module docstring), all None if the closed loop is unstable; None for ``ctrl=None``
    (a foreign controller FMU, whose law is unknown)."""
    if ctrl is None:
        return None
    if not is_stable(car, ctrl):
        return {"gain_margin_db": None, "gain_reduction_margin_db": None,
                "phase_margin_deg": None}
    per = [loop_margins(car, ctrl, j) for j in range(3)]
    k_hi = min(m["k_hi"] for m in per)
    k_lo = max(m["k_lo"] for m in per)
    return {"gain_margin_db": None if math.isinf(k_hi) else 20.0 * math.log10(k_hi),
            "gain_reduction_margin_db": (None if k_lo <= 0.0 else -20.0 * math.log10(k_lo)),
            "phase_margin_deg": min(m["phase_margin_deg"] for m in per)}
