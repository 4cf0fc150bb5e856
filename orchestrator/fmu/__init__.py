"""The FMU files: building them (``build``), the SSP export of a run's system (``ssp``) and the
digest of everything that decides a result, with the caches keyed by it (``keys``)."""
