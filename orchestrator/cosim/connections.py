"""The connections of the co-simulated system, as data (libcosim's ``connect_variables``).

One table, :data:`SIGNALS`, names every signal the FMUs exchange: which role gives it from
which output, which role takes it at which input. Roles: the one ``guideway``, per car k a
``car{k}`` (the vehicle FMU) and a ``ctrl{k}`` (the controller). A port name is a pattern in
``j`` (a car's or controller's magnet 1..3) or ``m`` (the guideway's port of car k's magnet j,
m = 3 (k - 1) + j)::

    car{k}.position_j                         -> guideway.position_m
    guideway.surface_m, surface_rate_m        -> car{k}.surface_j, surface_rate_j
    car{k}.airgap_j, airgap_rate_j, current_j -> ctrl{k}.<same>       (those it declares)
    ctrl{k}.voltage_j [, voltage_rate_j]      -> car{k}.voltage_j [, voltage_rate_j]
    car{k}.force_j, force_rate_j              -> guideway.force_m, force_rate_m

Everything else is built from the table, so that it is the one place a connection is defined:

- :func:`connections`, the list of ``(from_instance, from_variable, to_instance,
  to_variable)`` of a run (its cars, the ports its controller declares), which the SSP export
  writes (:mod:`orchestrator.fmu.ssp`) and :class:`orchestrator.cosim.system.CosimSystem` checks its
  port groups against;
- :func:`layout`, the transfer vector of one instance's inputs or outputs (one FMI call each):
  its variable names and the slice of every signal in it, which the port groups of
  :mod:`orchestrator.cosim.system` and the positions the master algorithms read and write
  (:mod:`orchestrator.cosim.master`) come from;
- the controller contract (:data:`CONTRACT_INPUTS`, :data:`CONTRACT_OUTPUTS`,
  ``docs/fmus.md`` §8).

Besides the connected signals an instance has outputs the master records without connecting
them (:data:`OBSERVED`) and inputs the master computes from connected signals (:data:`DERIVED`:
the surface's second and third time derivatives over a step).
"""

from __future__ import annotations

from typing import NamedTuple

#: magnets per car
N_MAG = 3
GUIDEWAY, CAR, CTRL = "guideway", "car", "ctrl"


class Signal(NamedTuple):
    """One exchanged signal (one value per magnet)."""

    name: str           #: the master's name of it (a key of :class:`Layout`)
    source: str         #: the role that gives it
    source_port: str    #: the source's output, a pattern in j or m
    target: str         #: the role that takes it
    target_port: str    #: the target's input, a pattern in j or m
    required: bool = True   #: False: a controller may lack its port (it is then unconnected)


#: every connected signal, in the order of the instances' transfer vectors and of the list
SIGNALS: tuple[Signal, ...] = (
    Signal("position", CAR, "position_{j}", GUIDEWAY, "position_{m}"),
    Signal("surface", GUIDEWAY, "surface_{m}", CAR, "surface_{j}"),
    Signal("surface_rate", GUIDEWAY, "surface_rate_{m}", CAR, "surface_rate_{j}"),
    Signal("airgap", CAR, "airgap_{j}", CTRL, "airgap_{j}", required=False),
    Signal("airgap_rate", CAR, "airgap_rate_{j}", CTRL, "airgap_rate_{j}", required=False),
    Signal("current", CAR, "current_{j}", CTRL, "current_{j}", required=False),
    Signal("voltage", CTRL, "voltage_{j}", CAR, "voltage_{j}"),
    Signal("voltage_rate", CTRL, "voltage_rate_{j}", CAR, "voltage_rate_{j}", required=False),
    Signal("force", CAR, "force_{j}", GUIDEWAY, "force_{m}"),
    Signal("force_rate", CAR, "force_rate_{j}", GUIDEWAY, "force_rate_{m}"),
)

#: outputs recorded but connected nowhere: role -> ((block name, port patterns), ...); ``s``
#: is a span 1..n_spans
OBSERVED: dict[str, tuple] = {
    GUIDEWAY: (("midspan", ("midspan_{s}",)),),
    CAR: (("motion", ("heave", "pitch", "heave_accel", "pitch_accel")),),
}
#: inputs the master computes from the connected surface (the Hermite cubic of a step)
DERIVED: dict[str, tuple] = {
    CAR: (("surface_accel", ("surface_accel_{j}",)), ("surface_jerk", ("surface_jerk_{j}",))),
}


class Connection(NamedTuple):
    """One connection, libcosim's ``connect_variables`` arguments (instance and variable names)."""

    from_instance: str
    from_variable: str
    to_instance: str
    to_variable: str


def instance_name(role: str, k: int) -> str:
    """The instance of ``role`` for car ``k`` (1-based): ``guideway``, ``car{k}``, ``ctrl{k}``."""
    return role if role == GUIDEWAY else f"{role}{k}"


def _port(pattern: str, k: int, j: int) -> str:
    return pattern.format(j=j, m=N_MAG * (k - 1) + j)


def _controller_port(sig: Signal) -> str | None:
    if sig.target == CTRL:
        return sig.target_port
    if sig.source == CTRL:
        return sig.source_port
    return None


#: the controller contract: the inputs a controller may declare, the outputs it must declare
CONTRACT_INPUTS = [sig.target_port.format(j=j) for sig in SIGNALS if sig.target == CTRL
                   for j in range(1, N_MAG + 1)]
CONTRACT_OUTPUTS = [sig.source_port.format(j=j) for sig in SIGNALS
                    if sig.source == CTRL and sig.required for j in range(1, N_MAG + 1)]


def controller_ports(inputs, outputs) -> tuple[list[str], list[str]]:
    """The controller variables a system connects, of those a controller declares.

    Parameters
    ----------
    inputs, outputs : iterable of str
        The controller's declared inputs and outputs.

    Returns
    -------
    (list of str, list of str)
        The contract's inputs it declares (each on its own, in :data:`CONTRACT_INPUTS`
        order) and its contract outputs: the required ones (whether declared or not: their
        absence is the caller's error) and an optional signal (``voltage_rate_j``) only when
        it declares it for all three magnets.
    """
    ins, outs = set(inputs), set(outputs)
    connected_out = []
    for sig in SIGNALS:
        if sig.source == CTRL:
            names = [sig.source_port.format(j=j) for j in range(1, N_MAG + 1)]
            if sig.required or all(n in outs for n in names):
                connected_out += names
    return [n for n in CONTRACT_INPUTS if n in ins], connected_out


def connections(n_cars: int, controller_ports=None) -> list[Connection]:
    """The connections of a train of ``n_cars`` cars, per car, magnet and :data:`SIGNALS` row.

    Parameters
    ----------
    n_cars : int
    controller_ports : iterable of str, optional
        The controller variables to connect (:func:`controller_ports` of what it declares);
        default: every port of the contract (the project's LQG and PID). A signal whose
        controller port is not among them is left out (a foreign controller without
        ``voltage_rate_j``, or with only some of the contract's inputs).

    Returns
    -------
    list of Connection
        ``(from_instance, from_variable, to_instance, to_variable)``, each input once.
    """
    declared = None if controller_ports is None else set(controller_ports)
    out = []
    for k in range(1, n_cars + 1):
        for j in range(1, N_MAG + 1):
            for sig in SIGNALS:
                cp = _controller_port(sig)
                if cp is not None and declared is not None and cp.format(j=j) not in declared:
                    continue
                out.append(Connection(instance_name(sig.source, k), _port(sig.source_port, k, j),
                                      instance_name(sig.target, k), _port(sig.target_port, k, j)))
    return out


class Layout:
    """The transfer vector of one port group: its variable names and each block's slice.

    Parameters
    ----------
    blocks : iterable of (str, list of str)
        ``(block name, variable names)`` in order; a block is a signal of :data:`SIGNALS`
        (one variable per magnet) or an :data:`OBSERVED` / :data:`DERIVED` one.
    """

    def __init__(self, blocks):
        self.names: list[str] = []
        self.slices: dict[str, slice] = {}
        for name, names in blocks:
            self.slices[name] = slice(len(self.names), len(self.names) + len(names))
            self.names.extend(names)

    def __getitem__(self, block: str) -> slice:
        return self.slices[block]

    def __contains__(self, block: str) -> bool:
        return block in self.slices

    def __len__(self) -> int:
        return len(self.names)

    def of(self, *blocks: str) -> list[str]:
        """The variable names of ``blocks``, in that order (a port group of a part)."""
        return [n for b in blocks for n in self.names[self.slices[b]]]


def layout(role: str, side: str, *, n_magnets: int = N_MAG, n_spans: int = 0,
           declared=None) -> Layout:
    """The inputs (``side="in"``) or outputs (``"out"``) of ``role`` as one transfer vector.

    The connected signals of the role in :data:`SIGNALS` order, then its :data:`OBSERVED`
    outputs or :data:`DERIVED` inputs. The guideway's signals run over its ``n_magnets``
    ports (m = 1..n_magnets), a car's and a controller's over j = 1..3; the midspans over
    s = 1..``n_spans``.

    Parameters
    ----------
    role : str
        ``"guideway"``, ``"car"`` or ``"ctrl"``.
    side : str
        ``"in"`` or ``"out"``.
    n_magnets, n_spans : int
        The guideway's used magnet ports and spans.
    declared : iterable of str, optional
        The variables to keep (a controller's that it declares and the system connects);
        default all.
    """
    have = None if declared is None else set(declared)
    count = n_magnets if role == GUIDEWAY else N_MAG
    blocks = []
    for sig in SIGNALS:
        pattern = sig.target_port if side == "in" else sig.source_port
        if (sig.target if side == "in" else sig.source) != role:
            continue
        names = [pattern.format(j=i, m=i) for i in range(1, count + 1)]
        if have is not None:
            names = [n for n in names if n in have]
        if names:
            blocks.append((sig.name, names))
    extra = (OBSERVED if side == "out" else DERIVED).get(role, ())
    for name, patterns in extra:
        names = []
        for p in patterns:
            if "{j}" in p:
                names += [p.format(j=j) for j in range(1, N_MAG + 1)]
            elif "{s}" in p:
                names += [p.format(s=s) for s in range(1, n_spans + 1)]
            else:
                names.append(p)
        blocks.append((name, names))
    return Layout(blocks)
