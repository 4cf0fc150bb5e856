"""maglev-cosim's orchestrator: the master algorithms over the FMUs, the studies on Dask, the
command line (``python -m orchestrator``), and the Python API (:mod:`orchestrator.api`):

>>> import orchestrator
>>> o = orchestrator.simulate(set={"train.speed_kmh": 80})     # doctest: +SKIP
>>> o.airgap_max_mm                                            # doctest: +SKIP

``simulate``, ``run_study``, ``criterion``, ``stability``, ``Outcome`` and ``StudyResult`` are
imported when first used, so that ``import orchestrator`` loads neither numpy, fmpy, Dask nor
matplotlib. The folders: ``cosim/`` (one co-simulation), ``fmu/`` (building the FMUs, the SSP
export, the cache keys), ``analysis/`` (stability, convergence, the controller comparison),
``studies/`` (the parametric studies), ``cli/`` (one module per command); the monolithic
reference solve is the physics' (:mod:`maglev.reference`).
"""

__all__ = ["simulate", "run_study", "criterion", "stability", "Outcome", "StudyResult"]


def __getattr__(name):
    if name in __all__:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'orchestrator' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *__all__])
