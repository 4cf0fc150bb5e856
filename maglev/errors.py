"""Exception hierarchy of maglev-cosim.

Every error a user can cause (bad parameter, unknown configuration key, unreadable data file)
derives from :class:`MaglevError` and carries a one-line message that names the offending
parameter and, where there is one, the allowed range. The command line turns these into a
message on stderr and exit code 2, without a traceback.
"""

from __future__ import annotations

import math


class MaglevError(Exception):
    """Base class of all errors raised by maglev-cosim on purpose."""


class ParameterError(MaglevError, ValueError):
    """A parameter value is out of its allowed range or of the wrong type."""


class ConfigError(MaglevError):
    """The configuration is malformed: unknown key, wrong table, unparsable value."""


class DataFileError(MaglevError):
    """A data file (roughness profile, modal data) is missing or malformed."""


class SimulationError(MaglevError):
    """A run failed midway; results up to the failure are kept by the caller."""


class GapError(SimulationError):
    """A magnet's gap left the model's range (:func:`gap_error` builds it); a co-simulation
    that is unstable at its step ends the same way."""


class GapClosedError(GapError):
    """A magnet touched the rail: z_0 + dz_j <= 0."""


class GapOpenedError(GapError):
    """A magnet's gap opened beyond twice the nominal gap (dz_j >= z_0): the linearised model
    is not valid there."""


def fixed_or_g(value: float, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals while that is short (below 1e6 in magnitude), else
    in %g style: a value of 1e300 from a broken FMU prints as ``1e+300``, not 300 digits."""
    v = float(value)
    if math.isfinite(v) and abs(v) < 1e6:
        return f"{v:.{digits}f}"
    return f"{v:.4g}"


def gap_error(magnet: int, t: float, x: float, dz: float, car: int | None = None) -> GapError:
    """The failure of a magnet whose gap fluctuation reached the nominal gap, with its message
    (the one place that builds it).

    Parameters
    ----------
    magnet : int
        The magnet, 1-based (front first).
    t : float
        Time of the failure [s].
    x : float
        Track position of the magnet [m].
    dz : float
        Gap fluctuation [m]: <= -z_0 the gap closed, >= z_0 it opened.
    car : int, optional
        The car, 1-based (a lone vehicle component does not know its car).

    Returns
    -------
    GapClosedError or GapOpenedError
        ``"car 1 magnet 2 touched the rail at t = 1.2340 s, x = 102.00 m (gap fluctuation
        -10.00 mm)"``, or ``"... opened beyond twice the nominal gap at ..."``.
    """
    who = f"magnet {magnet}" if car is None else f"car {car} magnet {magnet}"
    where = f"at t = {t:.4f} s, x = {x:.2f} m (gap fluctuation {fixed_or_g(1e3 * dz)} mm)"
    if dz < 0:
        return GapClosedError(f"{who} touched the rail {where}")
    return GapOpenedError(f"{who} opened beyond twice the nominal gap {where}")


class FMUError(MaglevError):
    """An FMU file is unusable before the run starts: not an FMU, not FMI 2.0 co-simulation,
    no binary for this platform, or it fails to instantiate or initialise (bad input, exit 2)."""


class OutputError(MaglevError):
    """An output location cannot be written (a file where a folder is needed, read-only, ...)."""


class Interrupted(MaglevError):
    """The user interrupted a command (SIGINT, i.e. Ctrl-C, or SIGTERM); exit code 130."""

    def __init__(self, signal_name: str = "SIGINT"):
        super().__init__(f"interrupted by {signal_name}")
        self.signal_name = signal_name


def check_range(name: str, value, lo: float | None = None, hi: float | None = None, *,
                unit: str = "", lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)`` or raise :class:`ParameterError` naming ``name`` and the range.

    Parameters
    ----------
    name : str
        Name of the parameter as the user wrote it (e.g. ``"train.speed_kmh"``).
    value : float
        The value to check; bools and non-numbers are refused.
    lo, hi : float or None
        Bounds; ``None`` means unbounded on that side.
    unit : str
        Unit printed in the message.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            import numpy as np
            if isinstance(value, np.generic) and np.isreal(value):
                value = float(value)
            else:
                raise TypeError
        except TypeError:
            raise ParameterError(f"{name} must be a number, got {value!r}") from None
    v = float(value)
    u = f" {unit}" if unit else ""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    rng = f"{'(' if lo_open or lo is None else '['}{lo_s}, {hi_s}{')' if hi_open or hi is None else ']'}"
    bad = not math.isfinite(v)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        bad = True
    if hi is not None and (v > hi or (hi_open and v == hi)):
        bad = True
    if bad:
        raise ParameterError(f"{name} = {value!r}{u} is out of range; allowed {rng}{u}")
    return v


def check_int(name: str, value, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``int(value)`` or raise :class:`ParameterError` for non-integers or out of range."""
    if isinstance(value, bool) or not isinstance(value, (int,)) and not (
            isinstance(value, float) and value.is_integer()):
        raise ParameterError(f"{name} must be an integer, got {value!r}")
    check_range(name, value, lo, hi)
    return int(value)


def check_choice(name: str, value, choices) -> str:
    """Return ``value`` if it is one of ``choices`` else raise naming the valid ones."""
    if value not in choices:
        valid = ", ".join(repr(c) for c in choices)
        raise ParameterError(f"{name} = {value!r} is not allowed; choose one of {valid}")
    return value
