"""The levitation controllers as data: :mod:`~maglev.control.registry`, the one table of the
shipped controllers that the configuration, the scenario, the components' parameters and the
orchestrator (system, SSP export, run summary, cache keys, stability analysis, FMU build,
comparisons) read. The laws themselves are :mod:`maglev.control.lqg` (the LQG design and
:class:`~maglev.control.lqg.LinearController`) and :mod:`maglev.control.pid` (PID);
:mod:`maglev.control.margins` gives the stability margins of one magnet's loop.
"""

from .registry import (CONTROLLERS, DEFAULT_KIND, ControllerSpec, comparison_series, get,
                       is_shipped, register)

__all__ = ["CONTROLLERS", "DEFAULT_KIND", "ControllerSpec", "comparison_series", "get",
           "is_shipped", "register"]
