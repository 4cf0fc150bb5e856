"""Shared pytest fixtures, and the end of the test process.

What a session fixture hands out is shared by every test after it: it comes read-only (the
``fmus`` mapping, the reference's arrays) or as a copy of its own (the reference's scenario
and configuration), so that a test cannot change what the next one sees. The FMU folders are
shared too: a test writes into its own ``tmp_path`` (a copy of the folder if it must change
or count what is in it), never into a fixture's folder; the runs' own caches there (the
loop pilot's, the stability check's) are keyed by everything that decides their content.
"""

import copy
import os
import sys

import pytest

_SESSION = {}


class ReadOnlyDict(dict):
    """A dict that refuses every change (``dict(d)`` is a copy to change); still a ``dict``
    for the code that checks, and it pickles and copies."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("this mapping is a session fixture's, shared by every test: change a "
                        "copy of it (dict(fmus))")

    __setitem__ = __delitem__ = __ior__ = _refuse
    clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self):
        return type(self), (dict(self),)

    def __copy__(self):
        return dict(self)

    def __deepcopy__(self, memo):
        return copy.deepcopy(dict(self), memo)


def _read_only(res):
    """``res`` (a RunResult) with every array read-only (in place: the cached one)."""
    for v in vars(res).values():
        if hasattr(v, "flags"):
            v.flags.writeable = False
    return res


def pytest_sessionstart(session):
    _SESSION["session"] = session


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Leave the process without the interpreter's teardown, once pytest has reported.

    The session loads about a hundred pythonfmu 0.7 instances into this process (fmpy and
    libcosim). Once in CI, after every test had passed and pytest had printed its summary,
    glibc aborted the teardown ("corrupted double-linked list", exit 134); the same was seen
    at the exit of a plain script of four co-simulations, with no FMU error. (pythonfmu also
    releases a slave's Python objects twice after the slave raised, which
    ``orchestrator.cosim.instances`` avoids.) The tests check the FMUs' results, not how the
    libraries unload, so the process ends here with pytest's exit status, as
    ``python -m orchestrator`` does. ``MAGLEV_TEST_TEARDOWN=1`` keeps the normal teardown.
    """
    if os.environ.get("MAGLEV_TEST_TEARDOWN") == "1" or "session" not in _SESSION:
        return
    status = int(_SESSION["session"].exitstatus)
    inst = sys.modules.get("orchestrator.cosim.instances")
    if inst is not None:            # the extracted FMU copies (os._exit skips atexit)
        inst.remove_extracted()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """The four FMUs, built once per test session into a temporary folder.

    Returns ``{"vehicle": path, "guideway": path, "controller": path, "pid": path}``
    (``pathlib.Path`` of the ``.fmu`` files; "controller" is the LQG), built by
    :func:`orchestrator.fmu.build.build_fmus` from the working tree.
    """
    from orchestrator.fmu.build import build_fmus

    out = tmp_path_factory.mktemp("fmus")
    paths = build_fmus(out)
    return ReadOnlyDict({name: paths[name] for name in ("vehicle", "guideway", "controller", "pid")})


@pytest.fixture(scope="session")
def pd_fmu(tmp_path_factory):
    """A foreign controller FMU (PD on the gap with a current loop), built from
    ``tests/foreign/pd_controller_fmu.py`` with plain pythonfmu: none of the project's code."""
    from pathlib import Path

    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "foreign" / "pd_controller_fmu.py"
    out = tmp_path_factory.mktemp("foreign")
    return Path(FmuBuilder.build_FMU(script, dest=out / "PDController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=True))


@pytest.fixture(scope="session")
def reference_cache():
    """Monolithic reference solutions shared by the tests of a session, by configuration
    (and ``rtol``, default solve_reference's): ``get(*sets) -> (scenario, result)``, each call
    a scenario of its own (a shallow copy with its own configuration: a test may set
    ``sc.config["cosim"][...]``) and a result whose arrays are read-only (its own
    ``info``)."""
    from maglev import config, scenario
    from maglev.reference import solve_reference

    cache = {}

    def get(*sets, controller=None, key=None, rtol=None):
        k = (tuple(sets), key, rtol)
        if k not in cache:
            sc = scenario.build(config.load(None, list(sets)))
            kw = {} if rtol is None else {"rtol": rtol}
            cache[k] = (sc, _read_only(solve_reference(sc, controller, **kw)))
        sc, res = cache[k]
        mine = copy.copy(sc)
        mine.config = copy.deepcopy(sc.config)
        res = copy.copy(res)
        res.info = dict(res.info)
        return mine, res
    return get


@pytest.fixture(scope="session")
def failing_fmu(tmp_path_factory):
    """A foreign controller FMU that raises in its step at ``fail_time``."""
    from pathlib import Path

    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "foreign" / "failing_controller_fmu.py"
    out = tmp_path_factory.mktemp("failing")
    return Path(FmuBuilder.build_FMU(script, dest=out / "FailingController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=True))


@pytest.fixture(scope="session")
def faulty_fmu(tmp_path_factory):
    """A foreign controller FMU with selectable faults (``tests/foreign/faulty_controller_fmu.py``:
    NaN output, failing initialisation, refused state, failing fmi2GetReal, a SIGINT from
    inside its own code)."""
    from pathlib import Path

    from pythonfmu.builder import FmuBuilder

    script = Path(__file__).parent / "foreign" / "faulty_controller_fmu.py"
    out = tmp_path_factory.mktemp("faulty")
    return Path(FmuBuilder.build_FMU(script, dest=out / "FaultyController.fmu",
                                     needsExecutionTool=False, canGetAndSetFMUstate=True))
