"""The registry of the shipped levitation controllers: one :class:`ControllerSpec` each.

Every place that depends on which controllers ship reads this table, and only it: the
configuration (:func:`maglev.config.controller_kind`: the allowed ``controller.kind``), the
scenario (:func:`maglev.scenario.build`: the validated ``[controller.parameters]``, the law as a
linear system for the monolithic reference and the margins), the components' parameters
(:func:`maglev.components.mapping.component_parameters`), and in the orchestrator the
co-simulated system (the in-process component, the FMU of the run), the SSP export (its
component table and ports), the run summary's ``controller`` entry, the cache keys (a shipped
kind is no file), the stability analysis (a shipped kind is analysed in process), the FMU
build (the slave script and model name) and the controller comparisons (their series).

A new shipped controller is its law (a module in ``maglev/``), its component (in
``maglev/components/controller.py``), its slave script (``fmus/<name>/<name>_fmu.py``) and one
:func:`register` call at the end of this module (``docs/architecture.md``, "A controller").

The entries are data: the component is named by its import path and loaded when asked for, so
that this module (and :mod:`maglev.config`, which imports it) imports neither the components
nor numpy; nothing here imports fmpy, pythonfmu or the orchestrator.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

#: the ``controller.kind`` of a foreign controller FMU (:func:`maglev.config.controller_kind`);
#: no shipped controller may take it
FOREIGN_KIND = "fmu"


@dataclass(frozen=True)
class ControllerSpec:
    """What the project needs to know of one shipped controller.

    Attributes
    ----------
    kind : str
        Its ``controller.kind`` (and ``run --controller``), e.g. ``"lqg"``.
    label : str
        Its short name in text: summaries, SSP descriptions, tables.
    component : str
        The component class as ``"module:Class"`` (:meth:`component_class` imports it).
    fmu_key : str
        Its key among the built FMUs (``orchestrator.fmu.build.FMUS``, the ``fmus`` dicts of
        a run, the SSP component table).
    model_name : str
        The FMU's model identifier (``<model_name>.fmu``).
    slave_script : str
        Its pythonfmu slave script, relative to the repository's root.
    settings : callable
        ``settings(parameters) -> object or None``: the ``[controller.parameters]`` table
        (a dict, SI) validated into what the controller takes (the PID's
        :class:`~maglev.control.pid.PIDGains`; the LQG takes none and refuses a non-empty table).
        Raises :class:`~maglev.errors.MaglevError` with one line naming the parameter.
    parameters : callable
        ``parameters(sc) -> dict``: the component's parameters of a
        :class:`~maglev.scenario.Scenario` beyond the car's (by port name, SI), from the
        scenario's ``controller_settings`` and configuration.
    law : callable
        ``law(sc) -> LinearController``: every car's control law as a linear system, designed
        for the run's car (the monolithic reference, the margins).
    variant_key : str or None
        The key of the ``[controller]`` table that names a variant of the controller
        (the LQG's ``"preset"``), shown beside the label; None when there is none.
    comparisons : tuple of (str, dict)
        The controller's series in the controller comparisons (``compare-controllers``, the
        ``controllers`` study): ``(label, {dotted key: value})``, the kind set by the
        registry; default one series of the label at the defaults.
    prepare : callable or None
        ``prepare()``: what the build computes into the ``maglev`` package before it packs
        any FMU (the LQG's design table, :func:`maglev.control.lqg.write_design_table`); it
        may raise OSError (a read-only package), which the build passes over.
    linear : bool
        Whether its component is linear time-invariant in its inputs (a linear law stepped
        exactly, as the LQG and the PID): the ``loop`` master then computes the controller's
        outputs after a re-step from its probed sensitivities instead of setting its inputs
        and reading them (exact to rounding, ``docs/orchestrator.md``, "The loop method").
        Default False (the outputs are read); a foreign controller FMU is never taken as
        linear.
    """

    kind: str
    label: str
    component: str
    fmu_key: str
    model_name: str
    slave_script: str
    settings: Callable[[dict], object]
    parameters: Callable[[object], dict]
    law: Callable[[object], object]
    variant_key: str | None = None
    comparisons: tuple = field(default=())
    prepare: Callable[[], None] | None = None
    linear: bool = False

    def component_class(self):
        """The component class (imported now)."""
        module, _, name = self.component.partition(":")
        return getattr(importlib.import_module(module), name)

    def variant(self, controller: dict) -> str | None:
        """The variant of the ``[controller]`` table ``controller`` (e.g. ``"paper"``), or None."""
        return None if self.variant_key is None else str(controller[self.variant_key])

    def summary_name(self, controller: dict) -> str:
        """The ``controller`` entry of ``summary.json``, e.g.
        ``"MaglevLQGController (LQG, preset paper)"``."""
        v = self.variant(controller)
        extra = "" if v is None else f", {self.variant_key} {v}"
        return f"{self.model_name} ({self.label}{extra})"

    def short_name(self, controller: dict) -> str:
        """The kind with its variant, e.g. ``"lqg (paper)"`` (the stability report's)."""
        v = self.variant(controller)
        return self.kind if v is None else f"{self.kind} ({v})"

    def series(self) -> list[tuple[str, dict]]:
        """Its series of the controller comparisons, each with ``controller.kind`` set."""
        rows = self.comparisons or ((self.label, {}),)
        return [(label, {"controller.kind": self.kind, **over}) for label, over in rows]


#: the shipped controllers by kind, in registration order (the default first)
CONTROLLERS: dict[str, ControllerSpec] = {}


def register(spec: ControllerSpec) -> ControllerSpec:
    """Add ``spec`` to :data:`CONTROLLERS`; returns it.

    Raises
    ------
    ValueError
        For a kind or FMU key already taken, or a kind that could be a controller FMU's path
        (``"fmu"``, a ``.fmu`` suffix, a path separator) or a built FMU's key of the vehicle
        or guideway.
    """
    k = spec.kind
    if (not k or k == FOREIGN_KIND or k.lower().endswith(".fmu") or "/" in k or "\\" in k):
        raise ValueError(f"controller kind {k!r} could be read as a controller FMU's path")
    if k in CONTROLLERS:
        raise ValueError(f"controller kind {k!r} is registered already")
    taken = {s.fmu_key for s in CONTROLLERS.values()} | {"vehicle", "guideway"}
    if spec.fmu_key in taken:
        raise ValueError(f"FMU key {spec.fmu_key!r} of controller {k!r} is taken")
    CONTROLLERS[k] = spec
    return spec


def get(kind: str) -> ControllerSpec:
    """The spec of the shipped controller ``kind`` (KeyError for any other)."""
    return CONTROLLERS[kind]


def is_shipped(kind) -> bool:
    """Whether ``kind`` is a shipped controller's (else a foreign FMU's path, or wrong)."""
    return kind in CONTROLLERS


def allowed_text() -> str:
    """The allowed kinds for a refusal: ``"lqg", "pid"``."""
    return ", ".join(f'"{k}"' for k in CONTROLLERS)


def comparison_series() -> list[tuple[str, dict]]:
    """Every shipped controller's series of the comparisons, in registration order."""
    return [row for spec in CONTROLLERS.values() for row in spec.series()]


# --------------------------------------------------------------------------------------------
# the shipped controllers: their hooks import the physics when called (this module stays light)
# --------------------------------------------------------------------------------------------

def _lqg_settings(parameters: dict):
    from ..errors import ConfigError
    if parameters:
        raise ConfigError("[controller.parameters] are for a controller that takes them (the "
                          "PID's gains, a controller FMU's); the LQG takes controller.preset "
                          "and softness")
    return None


def _lqg_parameters(sc) -> dict:
    c, w = sc.config["controller"], sc.weights
    return dict(preset=str(c["preset"]), softness=float(c["softness"]),
                gap_ref=float(w.gap_ref), accel_ref=float(w.accel_ref))


def _lqg_law(sc):
    from .lqg import design_lqg, lqg_as_linear
    return lqg_as_linear(design_lqg(sc.train.car, sc.weights))


def _lqg_prepare() -> None:
    from .lqg import DESIGN_TABLE, design_table_is_current, write_design_table
    if not design_table_is_current(DESIGN_TABLE):
        write_design_table(DESIGN_TABLE)


def _pid_settings(parameters: dict):
    from ..errors import ConfigError
    from .pid import GAIN_NAMES, PIDGains
    unknown = sorted(set(parameters) - set(GAIN_NAMES))
    if unknown:
        raise ConfigError(f"controller.parameters.{unknown[0]}: the PID has no such gain; "
                          f"its gains: {', '.join(GAIN_NAMES)}")
    return PIDGains(**parameters)


def _pid_parameters(sc) -> dict:
    return sc.controller_settings.as_dict()


def _pid_law(sc):
    from .pid import pid_law
    return pid_law(sc.controller_settings, sc.train.car)


#: the default ``controller.kind``
DEFAULT_KIND = register(ControllerSpec(
    kind="lqg", label="LQG", component="maglev.components.controller:ControllerComponent",
    fmu_key="controller", model_name="MaglevLQGController",
    slave_script="fmus/controller/controller_fmu.py",
    settings=_lqg_settings, parameters=_lqg_parameters, law=_lqg_law, prepare=_lqg_prepare,
    variant_key="preset", linear=True,
    comparisons=(("LQG paper", {"controller.preset": "paper"}),
                 ("LQG robust", {"controller.preset": "robust"})))).kind

register(ControllerSpec(
    kind="pid", label="PID", component="maglev.components.controller:PIDControllerComponent",
    fmu_key="pid", model_name="MaglevPIDController", slave_script="fmus/pid/pid_fmu.py",
    settings=_pid_settings, parameters=_pid_parameters, law=_pid_law, linear=True))
