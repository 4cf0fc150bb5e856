"""The paper's parametric studies on Dask: the case tables (``cases``), planning, the result
store and the Dask session (``study``), the workers' task and plugins (``workers``,
``worker_signals``), the report (``studyreport``), the design criterion (``criterion``) and the
calibration targets (``calibration``)."""
