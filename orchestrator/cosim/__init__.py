"""One co-simulation: the connections table, the FMU instances, the system of a run, the master
algorithms, the execution (clock, step controller, failures), the recorder, the loop pilot, the
supervised child process, a run's summary and its files.

Imports neither Dask nor matplotlib (``tests/test_architecture.py``): a figure's module is
imported by the function that draws it.
"""
