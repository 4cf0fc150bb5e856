"""Coupling stability of the fixed-step masters: the spectral radius of the one-step map.

A fixed-step co-simulation of linear components is a linear recurrence ``X_k+1 = Phi(h) X_k
+ (exogenous terms)`` in the state ``X`` of the whole co-simulation: every component's state
and held inputs and the master's signal store. It is stable when the spectral radius
``rho(Phi(h)) < 1``; the largest stable step is where ``rho`` first reaches 1. Two ways:

``matrix`` (the project's own components; :func:`one_step_matrix`)
    The columns of ``Phi`` are the responses of **one real master step** (:mod:`.master`,
    the same code as a run) of the in-process components (:mod:`maglev.components`, the
    FMUs' own code, exact discrete steps) to a perturbation of one coordinate of ``X``, from
    saved states (``get_state`` / ``set_state``). The components are linear (the magnet
    linearised at its operating point), so the differences are exact to round-off and the
    map follows the master's exchange pattern without a copy of it.
``growth`` (any FMU, e.g. a foreign controller, FMI only; :func:`perturbation_norms`)
    The state of an FMU is opaque, so the radius is measured as the growth per step of a
    perturbation: from the saved FMU states (``fmi2GetFMUstate``) the master's signal store
    (the inputs of the next step) is perturbed and the real co-simulation stepped, and the
    unperturbed run from the same states is subtracted (a power iteration).

Three loops (:func:`loop_config`), each a configuration of the same components:

``car-controller``
    One car and its controller standing on rigid smooth track: the levitation loop closed
    through the coupling.
``car-guideway``
    The configured train standing on the girders, by default with its centre over the
    midspan of the line's middle span, where the girder's compliance under the magnets, and
    so the coupling through force and surface, is largest (:func:`default_position`).
``moving``
    The train at its speed crossing a short line of girders: a periodic map (one girder
    length of travel), whose growth over the periods is the moving co-simulation's
    criterion. A run's largest stable step is the smaller of the car-controller and the moving
    loop's (:func:`analyze`); a standing train is far less stable than a moving one.

``python -m orchestrator stability`` (:mod:`orchestrator.cli.stability`) prints and plots them;
``run --step H`` warns before stepping when H is beyond the limit
(:func:`check_step_stability`). See ``docs/stability.md``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from maglev.control import registry as controllers
from maglev.errors import ConfigError, Interrupted, ParameterError, SimulationError

#: the fixed-step methods analysed by default
METHODS = ("jacobi", "gauss-seidel", "multirate")
LOOPS = ("car-controller", "car-guideway")

#: the train speed of the frozen loops [km/h] (the configuration needs a speed > 0)
FROZEN_SPEED_KMH = 1e-6

#: relative size of a perturbation (an affine map: any size gives the same differences, this
#: one keeps the round-off of the largest absolute signals, forces near 1e5 N, below 1e-9)
_REL = 1e-6


# --------------------------------------------------------------------------------------------
# the state of a co-simulation: components (in process) and the master's signal store
# --------------------------------------------------------------------------------------------

def _part(state, key):
    """The array ``key`` (``(name, index or None)``) of a master's state."""
    name, i = key
    v = state[name]
    return v if i is None else v[i]


class _Snapshot:
    """Saves and restores the whole co-simulation state: the instances (get/set state) and the
    master's own (:meth:`~orchestrator.cosim.master.Master.state` / ``restore``, the pair its
    rollback uses); and maps the perturbable part of it to a vector: the float arrays of the
    master's state (each element of a list of them) in its order (``STATE``), without the
    entries :meth:`~orchestrator.cosim.master.Master.state_fixed` names (the magnets'
    positions), then (``components``) those of the components' states."""

    def __init__(self, master, *, components: bool):
        self.m = master
        self.insts = master.sys.instances
        self.components = components
        st = master.state()
        fixed = master.state_fixed()
        self.store = []                     # (name, index in a list or None)
        for name in (k for k, v in st.items() if isinstance(v, (np.ndarray, list))):
            v = st[name]
            self.store += [(name, None)] if isinstance(v, np.ndarray) else \
                [(name, i) for i in range(len(v))]
        self.keep = [~fixed[name] if name in fixed and i is None
                     else np.ones(_part(st, (name, i)).size, dtype=bool)
                     for name, i in self.store]

    def save(self):
        return ([inst.get_state() for inst in self.insts], self.m.state())

    def restore(self, snap):
        st, state = snap
        for inst, s in zip(self.insts, st):
            inst.set_state(s)
        self.m.restore(state)

    def free(self, snap):
        if not self.components:
            for inst, s in zip(self.insts, snap[0]):
                inst.free_state(s)

    # -- the perturbable coordinates ----------------------------------------------------
    def _comp_parts(self, st):
        """(instance index, key, index array) of the float arrays of the components' states
        that evolve: their states and held inputs (not the times they were set, not the
        guideway's position inputs); the same at every step (cached)."""
        if getattr(self, "_parts", None) is not None:
            return self._parts
        parts = []
        for i, (inst, s) in enumerate(zip(self.insts, st)):
            for key in sorted(s):
                v = s[key]
                if key == "t_set" or not isinstance(v, np.ndarray) or v.dtype.kind != "f":
                    continue
                idx = np.arange(v.size)
                if key == "u_set":
                    names = inst.comp.input_names()
                    idx = np.array([j for j, n in enumerate(names)
                                    if not n.startswith("position_")], dtype=int)
                parts.append((i, key, idx))
        self._parts = parts
        return parts

    def vector(self, snap=None):
        """The perturbable coordinates of ``snap`` (default: the current state; of FMUs
        only the master's store, which holds every output they gave)."""
        if snap is None:
            state = self.m.state()
            st = ([inst.get_state() for inst in self.insts] if self.components else None)
        else:
            st, state = snap
        arrays = [_part(state, key) for key in self.store]
        pieces = [a.ravel()[keep] for a, keep in zip(arrays, self.keep)]
        if self.components:
            pieces += [st[i][key].ravel()[idx] for i, key, idx in self._comp_parts(st)]
        return np.concatenate(pieces)

    def perturbed(self, snap, dx):
        """A copy of ``snap`` with ``dx`` added to its perturbable coordinates."""
        st, state = snap
        state = {name: (list(v) if isinstance(v, list) else v) for name, v in state.items()}
        o = 0
        for (name, i), keep in zip(self.store, self.keep):
            a = _part(state, (name, i)).copy()
            c = int(keep.sum())
            flat = a.reshape(-1)            # a view: the copy is contiguous
            flat[keep] += dx[o:o + c]
            o += c
            if i is None:
                state[name] = a
            else:
                state[name][i] = a
        if self.components:
            st = [dict(s) for s in st]
            for i, key, idx in self._comp_parts(snap[0]):
                v = np.array(st[i][key], dtype=float, copy=True)
                v.ravel()[idx] += dx[o:o + idx.size]
                st[i] = {**st[i], key: v}
                o += idx.size
        return (st, state)


def _scales(x):
    return _REL * np.maximum(np.abs(x), 1.0)


def one_step_matrix(master, n_sub: int = 1, live=None):
    """The scaled one-step map ``D^-1 Phi D`` of an initialised master of in-process components
    at its current state (``n_sub`` steps: the period of a multirate master), by one real
    master step per coordinate of the state (:class:`_Snapshot`); the state is restored.
    ``live`` (indices): only those rows and columns (the others known to be no dynamics)."""
    snap = _Snapshot(master, components=True)
    s0 = snap.save()
    x0 = snap.vector(s0)
    d = _scales(x0)

    def step_from(s):
        snap.restore(s)
        for _ in range(n_sub):
            master.step()
        return snap.vector()

    x1 = step_from(s0)
    n = x0.size
    cols = np.arange(n) if live is None else np.asarray(live)
    J = np.empty((cols.size, cols.size))
    e = np.zeros(n)
    from maglev import interrupt
    for c, i in enumerate(cols):
        interrupt.check()                       # a safe point: between two steps
        e[i] = d[i]
        J[:, c] = ((step_from(snap.perturbed(s0, e)) - x1) / d)[cols]
        e[i] = 0.0
    snap.restore(s0)
    return J


def reduced(J, return_keep=False):
    """``J`` without the coordinates that no step changes (a row ``e_i``: a parameter of the
    store, eigenvalue exactly 1 that is no dynamics) and, repeatedly, those that nothing reads
    or that are always written with zero (a zero column or row: eigenvalue 0); the other
    eigenvalues are those of ``J``."""
    n = J.shape[0]
    eye = np.eye(n)
    # (1e-9: the round-off of (x + d) - x over d for d = 1e-6 x)
    const = np.all(np.abs(J - eye) < 1e-9, axis=1)
    keep = ~const
    while True:
        Jk = J[np.ix_(keep, keep)]
        dead = np.all(Jk == 0.0, axis=0) | np.all(Jk == 0.0, axis=1)
        if not dead.any():
            return (Jk, np.nonzero(keep)[0]) if return_keep else Jk
        keep[np.nonzero(keep)[0][dead]] = False


def spectral_radius(J) -> float:
    """The spectral radius of a one-step map from :func:`one_step_matrix`."""
    Jr = reduced(J)
    return float(np.abs(np.linalg.eigvals(Jr)).max()) if Jr.size else 0.0


# --------------------------------------------------------------------------------------------
# growth of a perturbation of the real co-simulation (FMI only)
# --------------------------------------------------------------------------------------------

def perturbation_norms(master, n_steps: int, seed: int = 0, n_sub: int = 1):
    """Norms of the difference between the co-simulation from its current state with its
    signal store perturbed (random, relative size 1e-6) and without, after each of ``n_steps``
    periods of ``n_sub`` steps. FMI only: the instances are saved and restored with
    get/set state, the FMUs' own states are never touched. Stops early when a value is no
    longer finite (the norms measured so far are returned: unstable); any other failure of an
    instance is raised (it is no answer about the coupling)."""
    from maglev import interrupt

    from ..cosim.instances import StepError

    snap = _Snapshot(master, components=False)
    s0 = snap.save()
    x0 = snap.vector(s0)
    d = _scales(x0)
    dx = d * np.random.default_rng(seed).standard_normal(x0.size)
    runs = []
    try:
        for delta in (np.zeros_like(x0), dx):
            snap.restore(snap.perturbed(s0, delta))
            out = []
            try:
                for _ in range(n_steps):
                    interrupt.check()           # a safe point: between two steps
                    for _ in range(n_sub):
                        master.step()
                    out.append(snap.vector())
            except (StepError, SimulationError) as e:
                # a perturbation grown until a gap left its range, or a value overflowed:
                # the growth is read from the steps before. Not so a value that is not
                # finite without any perturbation: the FMU returned it, nothing grew
                if isinstance(e, StepError) and (not e.not_finite or not delta.any()):
                    raise
            runs.append(out)
    finally:
        # an instance that reported an error has no state left to restore (pythonfmu released
        # it; a restore crashed the process): its error is the answer
        if not any(getattr(i, "failed", False) for i in snap.insts):
            snap.restore(s0)
            snap.free(s0)
    n = min(len(runs[0]), len(runs[1]))
    return np.array([_norm((runs[1][k] - runs[0][k]) / d) for k in range(n)])


def _norm(v) -> float:
    """The 2-norm of ``v`` scaled by its largest entry first: a perturbation grown to 1e156
    (an unstable step, before a value leaves the usable range) squares beyond the largest
    double, where ``np.linalg.norm`` gives inf with a RuntimeWarning."""
    m = float(np.abs(v).max()) if v.size else 0.0
    if m == 0.0 or not math.isfinite(m):
        return m
    w = v / m
    return m * math.sqrt(float(w.dot(w)))


def growth_rate(norms, first: int, last: int) -> float:
    """Growth per step of ``norms`` over ``[first, last]``: the slope of a straight line fitted
    to their logarithm (an oscillating mode's norm averages out); ``inf`` if the run stopped
    before ``last`` (it failed: unstable)."""
    if len(norms) <= last:
        return math.inf
    k = np.arange(first, last + 1)
    y = np.log(np.maximum(norms[first:last + 1], 1e-300))
    return float(np.exp(np.polyfit(k, y, 1)[0]))


# --------------------------------------------------------------------------------------------
# the loops
# --------------------------------------------------------------------------------------------

def loop_config(cfg: dict, loop: str) -> dict:
    """The configuration of ``loop`` from a run's configuration.

    Always: the magnet linearised at its operating point (the linearisation of the nonlinear
    one) and no roughness (an exogenous term, no part of the map). ``car-controller``: one car
    on rigid track, standing; ``car-guideway``: the train standing on the girders;
    ``moving``: the train at its speed over ``ceil(train / girder) + 3`` girders after a
    10 m lead-in (three girder lengths of travel with the whole train on the girders).
    """
    import copy
    cfg = copy.deepcopy(cfg)
    cfg["vehicle"]["magnet"] = "linear"
    cfg["roughness"]["level"], cfg["roughness"]["file"] = "none", ""
    g = cfg["guideway"]
    if loop in ("car-controller", "car-guideway"):
        # frozen: the map of a train standing at its position (the magnets move 1e-11 m in a
        # step, below the guideway's position match, so the mode shapes under them are fixed)
        cfg["train"]["speed_kmh"] = FROZEN_SPEED_KMH
    if loop == "car-controller":
        g["rigid"] = True
        g["girders"] = 1
        cfg["train"]["cars"] = 1
    elif loop == "moving":
        from maglev import scenario
        sc = scenario.build(cfg)
        Lg = sc.line.girder_length
        g["girders"] = int(min(20, math.ceil(sc.train.length_m / Lg) + 3))
        g["lead_in_m"] = 10.0
        g["lead_out_m"] = 1.0
    return cfg


def default_position(sc) -> float:
    """Where the train stands for the car-guideway loop [m]: its centre over the midspan of
    the line's middle span (the largest girder compliance under the magnets)."""
    mids = sc.line.midspan_positions()
    return float(mids[(len(mids) - 1) // 2])


class Loop:
    """One loop of a configuration: the spectral radius (or the growth per step) of any
    fixed-step method's one-step map at any step.

    Parameters
    ----------
    cfg : dict
        A resolved configuration (:func:`maglev.config.load`).
    loop : str
        ``"car-controller"``, ``"car-guideway"`` (standing) or ``"moving"``.
    fmus : dict, optional
        The built FMUs (:func:`orchestrator.fmu.build.fmu_paths`); needed for ``mode="fmi"``.
    controller_fmu : path, optional
        A foreign controller FMU (then ``mode`` is ``"fmi"``).
    position : float, optional
        Car-guideway loop: the train's centre [m] (default :func:`default_position`).
    mode : str, optional
        ``"matrix"`` (in-process components, the exact map) or ``"fmi"`` (the growth of a
        perturbation of the FMUs' co-simulation); default ``"matrix"`` unless a foreign
        controller is given. The moving loop is always a perturbation's growth.
    """

    def __init__(self, cfg, loop, *, fmus=None, controller_fmu=None, position=None, mode=None):
        from maglev import scenario

        from ..cosim.system import CosimSystem

        if loop not in LOOPS + ("moving",):
            raise ParameterError(f"loop = {loop!r}; allowed {', '.join(LOOPS)}, moving")
        self.loop = loop
        self.cfg = loop_config(cfg, loop)
        kind = self.cfg["controller"]["kind"]
        if controller_fmu is None and not controllers.is_shipped(kind):
            controller_fmu = kind
        self.mode = mode or ("fmi" if controller_fmu is not None else "matrix")
        if self.mode == "matrix" and controller_fmu is not None:
            raise ConfigError("a foreign controller FMU is analysed through FMI only")
        if self.mode == "fmi" and fmus is None:
            raise ConfigError("the FMI analysis needs the built FMUs (fmus=...)")
        sc = scenario.build(self.cfg, standing=loop in LOOPS)
        self.position = None
        if loop == "car-guideway":
            self.position = default_position(sc) if position is None else float(position)
            sc = sc.placed(self.position)
        self.sc = sc
        params = self.cfg["controller"]["parameters"]
        self.system = CosimSystem(sc, None if self.mode == "matrix" else fmus,
                                  controller_fmu=controller_fmu, controller_parameters=params)
        self._live = {}

    def master(self, method, h):
        from ..cosim.master import ALGORITHMS, make_master
        cs = self.cfg["cosim"]
        kw = dict(controller_period=cs["controller_period_s"], max_iterations=cs["max_iterations"],
                  tolerance=0.0 if method == "iterative" else cs["tolerance"])
        kw = {k: v for k, v in kw.items() if k in ALGORITHMS[method].options}
        # a linear model: the absolute gap is no limit of the map (the components step on past
        # a closed gap, as the FMUs do: the check is the master's)
        m = make_master(method, self.system, h, gap_check=False, **kw)
        m.initialize()
        return m

    def radius(self, method: str, h: float) -> float:
        """Spectral radius of ``method``'s one-step map at step ``h`` [s] (``matrix``), or the
        growth per step of a perturbation (``fmi`` and the moving loop); for multirate per
        step over its period (``controller_period / h`` steps): the period's to ``1 / n``."""
        m = self.master(method, h)
        n_sub = getattr(m, "_ctrl_sample_every", 1)
        if self.loop == "moving":
            return self._moving_growth(m, h, n_sub)
        if self.mode == "matrix":
            # the coordinates that are no dynamics (parameters, values nothing reads) are
            # the same at every step: found once per method, then left out
            live = self._live.get(method)
            J = one_step_matrix(m, n_sub, live)
            Jr, keep = reduced(J, return_keep=True)
            if live is None:
                self._live[method] = keep
            r = float(np.abs(np.linalg.eigvals(Jr)).max()) if Jr.size else 0.0
            return r ** (1.0 / n_sub)
        # a standing car: the slowest mode that matters decays within ~1 s
        n = int(min(4000, max(300, math.ceil(1.5 / (h * n_sub)))))
        norms = perturbation_norms(m, n, n_sub=n_sub)
        return growth_rate(norms, n // 2, n - 1) ** (1.0 / n_sub)

    def _moving_growth(self, m, h, n_sub):
        sc = self.sc
        # periods (of n_sub steps) from the whole train on the girders (after one girder of
        # travel to settle) to the front magnet's leaving them
        per = h * n_sub
        t_on = (-sc.x_front0 - float(sc.offsets.min()) + sc.line.girder_length) / sc.V
        t_off = (sc.line.total_length - sc.x_front0) / sc.V
        first, last = int(math.ceil(t_on / per)), int(math.floor(t_off / per)) - 1
        norms = perturbation_norms(m, last + 1, n_sub=n_sub)
        return growth_rate(norms, first, last) ** (1.0 / n_sub)

    def close(self):
        self.system.terminate()


# --------------------------------------------------------------------------------------------
# the sweep and the largest stable step
# --------------------------------------------------------------------------------------------

#: the steps of the sweep [s]: 1 ms to 90.5 ms, a factor sqrt(2) apart
GRID = tuple(0.001 * 2.0 ** (k / 2) for k in range(14))
#: relative width to which the largest stable step is bisected
BISECT_REL = 0.01


def largest_stable(f, grid=GRID, *, full: bool = False, rel: float = BISECT_REL):
    """The largest step below which ``f(h) < 1`` on the whole grid (the first crossing),
    bisected (geometrically) to ``rel``; with the evaluated points.

    Returns
    -------
    limit : float or None
        [s]; 0.0 if ``f`` >= 1 at the grid's first step, None if < 1 on the whole grid.
    points : list of (h, f(h))
        In ascending ``h``; ``full`` evaluates the whole grid, else up to one point past the
        crossing.
    """
    pts = []
    limit = None
    for i, h in enumerate(grid):
        r = f(h)
        pts.append((h, r))
        if r >= 1.0 and limit is None:
            if i == 0:
                limit = 0.0
            else:
                lo, hi = grid[i - 1], h
                while hi / lo > 1.0 + rel:
                    mid = math.sqrt(lo * hi)
                    rm = f(mid)
                    pts.append((mid, rm))
                    lo, hi = (mid, hi) if rm < 1.0 else (lo, mid)
                limit = lo
            if not full:
                break
    return limit, sorted(pts)


def largest_stable_below(f, h_top: float, grid=GRID, *, rel: float = BISECT_REL):
    """The largest stable step not above ``h_top``: ``f(h_top) < 1`` gives None (the loop does
    not lower ``h_top``), else the grid is searched downward to its first stable step and the
    crossing above it bisected to ``rel``. The small steps, where a run is long, are only
    evaluated when needed. Returns ``(limit, points)`` as :func:`largest_stable`."""
    pts = [(h_top, f(h_top))]
    if pts[0][1] < 1.0:
        return None, pts
    hi = h_top
    for h in sorted((g for g in grid if g < h_top * (1 - 1e-9)), reverse=True):
        r = f(h)
        pts.append((h, r))
        if r < 1.0:
            lo = h
            while hi / lo > 1.0 + rel:
                mid = math.sqrt(lo * hi)
                rm = f(mid)
                pts.append((mid, rm))
                lo, hi = (mid, hi) if rm < 1.0 else (lo, mid)
            return lo, sorted(pts)
        hi = h
    return 0.0, sorted(pts)


def analyze(cfg, *, methods=METHODS, loops=("car-controller", "moving", "car-guideway"), fmus=None, controller_fmu=None,
            grid=GRID, progress=None):
    """The stability analysis of a configuration (``python -m orchestrator stability``).

    Returns
    -------
    dict
        ``loops``: per loop its ``mode``, ``position_m`` (car-guideway), and per method
        ``limit_s`` (largest stable step) and ``points`` ([h, radius] pairs); ``limit_s``: per
        method the largest stable step of a run (the smaller of the car-controller and the
        moving loop's).
    """
    import copy

    from maglev import interrupt

    # multirate is swept with its controllers sampled every step (a configured period would
    # not divide most steps of the sweep)
    cfg = copy.deepcopy(cfg)
    cfg["cosim"]["controller_period_s"] = 0.0
    out = {"loops": {}, "limit_s": {}}
    if cfg["guideway"]["rigid"]:        # no girders: the car-controller loop is all there is
        loops = [lp for lp in loops if lp == "car-controller"]
    for loop in loops:
        t0 = time.perf_counter()
        L = Loop(cfg, loop, fmus=fmus, controller_fmu=controller_fmu)
        # matrix: the exact radius of the map; growth: a perturbation's growth per step
        entry = {"mode": "matrix" if L.mode == "matrix" and loop != "moving" else "growth",
                 "methods": {}}
        if L.position is not None:
            entry["position_m"] = L.position
        full = L.mode == "matrix" and loop != "moving"
        try:
            for method in methods:
                def f(h, method=method):
                    interrupt.check()
                    return L.radius(method, h)
                cc = out["loops"].get("car-controller", {}).get("methods", {}).get(method)
                if loop == "moving" and cc is not None:
                    # only whether the girders lower the car-controller loop's limit matters
                    top = cc["limit_s"] or grid[-1]
                    limit, pts = largest_stable_below(f, top, grid) if top else (0.0, [])
                    extra = {"searched_below_s": top}
                else:
                    limit, pts = largest_stable(f, grid, full=full)
                    extra = {}
                entry["methods"][method] = {"limit_s": limit,
                                            "points": [[h, r] for h, r in pts], **extra}
                if progress:
                    progress(loop, method, limit)
        finally:
            L.close()
        entry["wall_time_s"] = time.perf_counter() - t0
        out["loops"][loop] = entry
    for method in methods:
        lims = [out["loops"][lp]["methods"][method]["limit_s"] for lp in ("car-controller", "moving")
                if lp in out["loops"]]
        lims = [x for x in lims if x is not None]
        out["limit_s"][method] = min(lims) if lims else None
    return out
    return out


def fmt_limit(x):
    if x is None:
        return f"> {GRID[-1] * 1e3:.1f} ms"
    if x == 0.0:
        return f"< {GRID[0] * 1e3:.1f} ms"
    return f"{x * 1e3:.2f} ms"


def table(result) -> str:
    """The printed table: the radius of every loop and method on the grid, then the limits."""
    cols = [(lp, m) for lp, e in result["loops"].items() for m in e["methods"]]
    lines = ["h [ms]   " + "  ".join(f"{(lp + ' ' + m)[:22]:>22}" for lp, m in cols)]
    steps = sorted({h for lp, m in cols for h, _ in result["loops"][lp]["methods"][m]["points"]})
    for h in steps:
        row = []
        for lp, m in cols:
            d = dict((round(a, 12), b) for a, b in result["loops"][lp]["methods"][m]["points"])
            r = d.get(round(h, 12))
            row.append(f"{r:>22.5f}" if r is not None and math.isfinite(r) else
                       f"{'inf' if r is not None else '':>22}")
        lines.append(f"{h * 1e3:7.3f}  " + "  ".join(row))
    lines.append("")
    for lp, e in result["loops"].items():
        where = f" (train centred at x = {e['position_m']:g} m)" if "position_m" in e else ""
        lims = ", ".join(f"{m} {fmt_limit(v['limit_s'])}" if v["limit_s"] is not None
                         or "searched_below_s" not in v else
                         f"{m} >= {v['searched_below_s'] * 1e3:.2f} ms (not below the "
                         f"car-controller loop's)" for m, v in e["methods"].items())
        lines.append(f"largest stable step, {lp}{where} [{e['mode']}]: {lims}")
    lines.append("largest stable step of a run: " + ", ".join(
        f"{m} {fmt_limit(v)}" for m, v in result["limit_s"].items()))
    return "\n".join(lines)


def plot(result, path, title=""):
    """The radius against the step, one panel per loop, one curve per method."""
    from maglev.report import atomic_write, new_figure

    loops = list(result["loops"])
    fig = new_figure(figsize=(4.5 * len(loops), 3.8))
    axes = fig.subplots(1, len(loops), squeeze=False)
    for ax, lp in zip(axes[0], loops):
        e = result["loops"][lp]
        for m, v in e["methods"].items():
            pts = [(h, r) for h, r in v["points"] if math.isfinite(r)]
            if pts:
                h, r = zip(*pts)
                line, = ax.semilogx(np.array(h) * 1e3, r, "o-", ms=3, label=m)
                if v["limit_s"]:
                    ax.axvline(v["limit_s"] * 1e3, color=line.get_color(), ls=":", lw=1)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("communication step h [ms]")
        ax.set_ylabel("spectral radius / growth per step")
        name = lp + (f" (x = {e['position_m']:g} m)" if "position_m" in e else "")
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0.9, 1.2)
        ax.set_xlim(0.8e3 * GRID[0], 1.25e3 * GRID[-1])
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"), mode="path")


# --------------------------------------------------------------------------------------------
# the command and the warning of run
# --------------------------------------------------------------------------------------------


#: the cache of the checks of ``run --step`` (in the FMUs' folder): growth by loop, method, step
CHECK_CACHE = "stability-check-cache.json"
#: the most iterations per step of ``iterative`` that the check of ``run --step`` runs: its
#: cost grows with them (at 6 ms on the shared 2-core machine: gauss-seidel 2 s, iterative
#: at the default 10 iterations 21 s, at 40 iterations 87 s, at 1000 it took minutes);
#: beyond it the check is skipped with a note
CHECK_MAX_ITERATIONS = 10


def _check_key(cfg, loop, method, h, fmus, controller_fmu=None) -> str:
    """What the growth of ``loop`` at ``h`` depends on: the loop's configuration (no
    roughness, no output settings), the method, the step, and
    :func:`orchestrator.fmu.keys.result_digest`'s code (this module, the masters, ...), FMU
    bytes, library versions and patched constants."""
    from ..fmu.keys import result_digest

    c = loop_config(cfg, loop)
    c.pop("output", None)
    return result_digest("stability check", c, loop, method, repr(float(h)), fmus=fmus,
                         controller_kind=c["controller"]["kind"], controller_fmu=controller_fmu)


def check_step_stability(cfg, method: str, h: float, *, fmus, controller_fmu=None,
                         cache_dir=None) -> str | None:
    """The warning of ``run --step``: one line if the step ``h`` is unstable for ``method``
    in the car-controller loop or for the moving train on the girders, else None; or one
    ``note:`` line when the check is not made: ``iterative`` beyond
    :data:`CHECK_MAX_ITERATIONS` iterations per step, or an FMU that returns a value that is
    not finite in the unperturbed co-simulation (no sign of instability: the run meets it
    and says so).

    Through FMI only (the run's FMUs, so a foreign controller is checked the same way and no
    design is repeated in process): the growth per step of a perturbation in each loop at ``h``
    (:meth:`Loop.radius`), the moving train's only when the car-controller loop is stable:
    about a second of stepping at 6 ms, more at smaller steps (``--no-stability-check`` skips
    it). ``cache_dir``: a folder where the growths are kept (:data:`CHECK_CACHE`), so that
    the same check is free the next time.
    """
    from pathlib import Path

    from ..cosim.instances import StepError
    from ..fmu.keys import read_cache, write_cache

    n_it = int(cfg["cosim"]["max_iterations"])
    if method == "iterative" and n_it > CHECK_MAX_ITERATIONS:
        return (f"note: --step {h:g} s is not checked for stability: the check would repeat "
                f"each step of iterative cosim.max_iterations = {n_it} times, and it runs up "
                f"to {CHECK_MAX_ITERATIONS} (python -m orchestrator stability --method "
                f"iterative computes the limit)")
    cache, path = {}, None
    if cache_dir is not None:
        path = Path(cache_dir) / CHECK_CACHE
        cache = read_cache(path)
    found, notes = [], []
    changed = False
    for loop in ("car-controller", "moving"):
        if loop == "moving" and (cfg["guideway"]["rigid"] or found or notes):
            continue
        key = _check_key(cfg, loop, method, h, fmus, controller_fmu)
        g = cache.get(key)
        try:            # a damaged entry (not a number, nor "inf") is measured again
            g = None if g is None or isinstance(g, bool) else float(g)
        except (TypeError, ValueError):
            g = None
        if g is not None and math.isnan(g):
            g = None
        if g is None:
            try:
                L = Loop(cfg, loop, fmus=fmus, controller_fmu=controller_fmu, mode="fmi")
                try:
                    g = L.radius(method, h)
                finally:
                    L.close()
            except Interrupted:
                raise
            except StepError as e:
                if e.not_finite:
                    # the unperturbed co-simulation met it: the FMU returned it, nothing grew
                    notes.append(f"note: the stability check of --step {h:g} s stopped in "
                                 f"the {loop} loop: {e} (the FMU returned it without any "
                                 f"perturbation, no sign of an unstable step)")
                continue
            except Exception:
                # an FMU that fails here fails the run too, which says why: no warning
                continue
            cache[key] = g if math.isfinite(g) else "inf"
            changed = True
        g = float(g)
        if not g < 1.0:
            what = "the car-controller loop" if loop == "car-controller" else "the train on the girders"
            how = "without bound" if not math.isfinite(g) else f"by {g:.4f} per step"
            found.append(f"{what} (a perturbation grows {how})")
    if changed and path is not None:
        write_cache(path, cache)
    if notes:
        return notes[0]
    if not found:
        return None
    return (f"warning: --step {h:g} s is beyond the largest stable step of {method} for "
            f"{' and '.join(found)}: the co-simulation is unstable "
            f"(python -m orchestrator stability gives the limit)")
