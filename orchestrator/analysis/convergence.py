"""Convergence of a co-simulation to the monolithic reference: errors and observed orders.

``study(sc, ref, method, steps)`` co-simulates ``sc`` with ``method`` at every step of
``steps`` and returns, per step, the errors of the gap histories and midspan deflections
(max over time and magnets / spans, relative to the reference's peak) and of the max gap and
DMF; ``observed_orders(errors)`` gives log2 of the error ratios of successive halvings.
The steps must be integer multiples or divisors of the reference's sample step, so that both
are compared at the same instants.
"""

from __future__ import annotations

import numpy as np

from maglev.metrics import dmf, max_gap


def errors(sc, res, ref) -> dict:
    """Errors of ``res`` against ``ref`` (both RunResults of scenario ``sc``): at the
    instants they share (a step that divides the reference's sample step is compared at the
    reference's samples), and of the max gap and DMF of each over its own samples."""
    dt = ref.time[1] - ref.time[0]
    idx = np.round(res.time / dt).astype(int)
    on_grid = np.abs(res.time - idx * dt) < 1e-9
    per = dt / (res.time[1] - res.time[0]) if len(res.time) > 1 else 1.0
    if not (on_grid.all() or abs(per - round(per)) < 1e-9):
        raise ValueError("co-simulation steps must be multiples or divisors of the reference's "
                         "sample step")
    ok = on_grid & (idx < len(ref.time))
    idx = idx[ok]
    e = {
        "gap": float(np.abs(res.airgap[ok] - ref.airgap[idx]).max() / np.abs(ref.airgap).max()),
        "max_gap": float(abs(max_gap(sc, res) / max_gap(sc, ref) - 1.0)),
    }
    if not sc.line.rigid:
        e["midspan"] = float(np.abs(res.midspan[ok] - ref.midspan[idx]).max()
                             / np.abs(ref.midspan).max())
        e["dmf"] = float(abs(dmf(sc, res).max() / dmf(sc, ref).max() - 1.0))
    return e


def study(sc, ref, method: str, steps, *, in_process: bool = True, fmus=None, **kw) -> list[dict]:
    """Errors of ``method`` at each step (a list of dicts with ``step`` and the errors)."""
    from ..cosim.run import cosimulate
    out = []
    for h in steps:
        res, m, _ = cosimulate(sc, method=method, step=h, in_process=in_process, fmus=fmus, **kw)
        if res.status != "ok":
            out.append({"step": h, "failed": res.message})
            continue
        e = errors(sc, res, ref)
        e.update(step=h, iterations=m.n_iterations, cap_hits=m.n_cap_hits,
                 wall_s=res.info["wall_time_s"])
        out.append(e)
    return out


def observed_orders(rows, key="gap") -> list[float]:
    """log2(e(h) / e(h/2)) for successive rows (steps halving)."""
    e = [r.get(key, np.nan) for r in rows]
    return [float(np.log2(a / b)) for a, b in zip(e[:-1], e[1:])]
