"""The paper's parametric studies on Dask, one module per role: the case tables (``cases``),
the cases of a study and their keys (``plan``), the result store on disk and its CSV tables
(``store``), the Dask session (``session``), the workers' task and plugins (``workers``,
``worker_signals``), the orchestration around them that the API calls (``study``), the figures,
findings and report (``report``), the design criterion (``criterion``) and the calibration
targets (``calibration``); docs/architecture.md, "The data flow"."""
