"""The layering rules of docs/architecture.md, read from the sources (static: no build, no run).

The physics (``maglev/``) imports neither fmpy, pythonfmu nor ``orchestrator``; a slave script
(``fmus/``) never imports ``orchestrator``; the monolithic reference never reaches the
co-simulation's coupling code; no tracked file names a path outside the repository; the
project's modules import each other without cycles; the modules of ``orchestrator/studies/``
import each other only as their roles allow, and the planning, the store and the report
import no Dask.
"""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("maglev", "orchestrator")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(f): f for top in PROJECT for f in (ROOT / top).rglob("*.py")}


def _imports(path: Path, package: str | None = None) -> set[str]:
    """Every module ``path`` imports, anywhere in the file (inside functions too): absolute
    names; ``from package import name`` gives ``package.name`` where that is a module."""
    if package is None:
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in MODULES else mod)
    return out


def _top(names):
    return {n.split(".")[0] for n in names}


def test_the_module_table_is_read():
    # the checks below would pass vacuously on an empty table
    assert {"maglev.reference", "maglev.components.vehicle", "orchestrator.cli"} <= set(MODULES)
    assert "orchestrator.cosim.master" in _imports(MODULES["orchestrator.cosim.run"])


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n.startswith("maglev")))
def test_the_physics_imports_no_fmi_library_nor_the_orchestrator(name):
    bad = _top(_imports(MODULES[name])) & {"fmpy", "pythonfmu", "orchestrator"}
    assert not bad, f"{name} imports {sorted(bad)}"


def test_slave_scripts_import_no_orchestrator():
    scripts = sorted((ROOT / "fmus").rglob("*.py"))
    assert len(scripts) >= 5                      # the four scripts and their slave module
    for f in scripts:
        bad = _top(_imports(f, package="")) & {"orchestrator"}
        assert not bad, f"{f.relative_to(ROOT)} imports the orchestrator"


def test_figures_use_the_object_api():
    """Library code changes no global state of its caller (issue 20): every figure of the
    project (its modules, the slave scripts, the benchmarks) is a ``matplotlib.figure.Figure``
    with its own Agg canvas (``maglev.report.new_figure``); none imports pyplot or calls
    ``matplotlib.use``, which set matplotlib's process-wide backend and figure registry."""
    files = [f for top in (*PROJECT, "fmus", "benchmarks") for f in (ROOT / top).rglob("*.py")]
    assert len(files) > 40
    for f in files:
        names = _imports(f, package="")
        assert "matplotlib.pyplot" not in names, f"{f.relative_to(ROOT)} imports pyplot"
        assert not re.search(r"matplotlib\.use\(", f.read_text()), \
            f"{f.relative_to(ROOT)} calls matplotlib.use"


def _closure(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m in seen or m not in MODULES:
            continue
        seen.add(m)
        todo.extend(_imports(MODULES[m]))
    return seen


def test_the_reference_does_not_use_the_coupling_code():
    """The monolithic reference checks the co-simulation, so it shares none of its coupling:
    not the masters and their instances (``orchestrator``), nor the co-simulation components
    with their input model over a step (``maglev.components``), directly or through another
    module."""
    reached = _closure("maglev.reference")
    assert "maglev.scenario" in reached and "maglev.vehicle" in reached
    bad = sorted(m for m in reached if m.startswith(("orchestrator", "maglev.components")))
    assert not bad, f"maglev.reference reaches {bad}"


#: pieces of paths outside the repository (written split, so that this file does not hold them)
_OUTSIDE = re.compile("|".join([r"\.\./" + "shared", "/" + "work/", "shared/" + "spec",
                                "/" + "home/", "/" + "Users/", "/" + "tmp/" + "pytest"]))


def test_no_tracked_file_names_a_path_outside_the_repository():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    assert "README.md" in files
    hits = []
    for name in files:
        try:
            text = (ROOT / name).read_text()
        except (UnicodeDecodeError, FileNotFoundError):       # figures; a file being deleted
            continue
        for k, line in enumerate(text.splitlines(), 1):
            if _OUTSIDE.search(line):
                hits.append(f"{name}:{k}: {line.strip()}")
    assert not hits, "\n".join(hits)


#: cycles allowed by name (none: run.py takes ``finish`` from orchestrator.cosim.outcome)
KNOWN_CYCLE_EDGES: set = set()


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    """No two project modules import each other, directly or around a loop (imports inside
    functions count: they only hide a cycle)."""
    graph = {m: {i for i in _imports(f) if i in MODULES and i != m} for m, f in MODULES.items()}
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]    # the detector
    for a, b in KNOWN_CYCLE_EDGES:
        graph[a].discard(b)
    assert _cycles(graph) == []


def test_the_cosim_package_imports_neither_dask_nor_matplotlib():
    """``orchestrator.cosim`` with every module in it (one co-simulation, in a script or a
    notebook) loads neither Dask nor matplotlib: a figure's module is imported where it is
    drawn, a cluster only by the studies. In a fresh interpreter, so that nothing another test
    imported counts."""
    code = ("import importlib, pkgutil, orchestrator.cosim as c\n"
            "for m in pkgutil.iter_modules(c.__path__):\n"
            "    importlib.import_module('orchestrator.cosim.' + m.name)\n")
    assert _loaded_after(code, {"dask", "distributed", "matplotlib"}) == []


def _loaded_after(code: str, names: set) -> list[str]:
    """Which of the top-level packages ``names`` a fresh interpreter has loaded after ``code``."""
    code += "import sys\nprint(' '.join(sorted({k.split('.')[0] for k in sys.modules})))\n"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    return sorted(set(p.stdout.split()) & names)


#: what each module of ``orchestrator/studies/`` may import of that package (docs/architecture.md,
#: "orchestrator/studies/"): the planning, the store and the report stand apart from the Dask
#: session, which uses the planning (the project version), the store and the workers' task
STUDY_IMPORTS = {
    "cases": set(),
    "plan": {"cases"},
    "store": set(),
    "session": {"plan", "store", "workers"},
    "workers": set(),
    "worker_signals": set(),
    "study": {"plan", "session"},
    "report": {"cases", "calibration", "store"},
    "criterion": set(),
    "calibration": set(),
}
#: the modules of ``orchestrator/studies/`` that import no Dask, directly or through another
#: module: a study's cases, its stored results and its report are read without a cluster
STUDY_NO_DASK = ("cases", "plan", "store", "report", "criterion", "calibration")


def test_the_study_modules_import_each_other_by_their_roles():
    """Every module of ``orchestrator/studies/`` has its row in :data:`STUDY_IMPORTS` (a new
    module says what it may use) and imports no other module of the package than its row's."""
    pkg = "orchestrator.studies."
    have = {m[len(pkg):] for m in MODULES if m.startswith(pkg)}
    assert have == set(STUDY_IMPORTS), f"rows missing or stale: {sorted(have ^ set(STUDY_IMPORTS))}"
    for name, allowed in STUDY_IMPORTS.items():
        used = {i[len(pkg):] for i in _imports(MODULES[pkg + name]) if i.startswith(pkg)}
        assert used <= allowed, f"orchestrator.studies.{name} imports {sorted(used - allowed)}"


@pytest.mark.parametrize("name", STUDY_NO_DASK)
def test_planning_store_and_report_import_no_dask(name):
    """The closure of the module (every project module it reaches, imports inside functions
    included) imports neither dask nor distributed."""
    reached = _closure(f"orchestrator.studies.{name}")
    bad = sorted(m for m in reached if _top(_imports(MODULES[m])) & {"dask", "distributed"})
    assert not bad, f"orchestrator.studies.{name} reaches Dask through {bad}"


def test_the_planning_and_the_store_load_no_dask():
    """The same at run time, in a fresh interpreter: planning a study and reading its store
    and report load neither dask nor distributed."""
    code = "import orchestrator.studies.plan, orchestrator.studies.store, orchestrator.studies.report\n"
    assert _loaded_after(code, {"dask", "distributed"}) == []


def test_a_run_on_simple_spans_imports_no_scipy():
    """The run's path (the command's and the API's modules, the co-simulation package, the
    baseline's scenario, its components stepping) loads no scipy module: scipy.linalg alone
    is about 0.3 s of a fresh process (docs/orchestrator.md, "Imports of a fresh run"); the
    discretisations take the numpy ``expm``. In a fresh interpreter."""
    code = ("import importlib, pkgutil, orchestrator.cosim as c\n"
            "for m in pkgutil.iter_modules(c.__path__):\n"
            "    importlib.import_module('orchestrator.cosim.' + m.name)\n"
            "import orchestrator.api, orchestrator.cli.run\n"
            "from orchestrator.cosim.run import cosimulate\n"
            "from maglev import config, scenario\n"
            "sc = scenario.build(config.load(None, ['guideway.girders=1', 'train.cars=1', "
            "'guideway.lead_in_m=10', 'guideway.lead_out_m=1']))\n"
            "res, m, _ = cosimulate(sc, fmus='in-process', method='loop')\n"
            "assert res.status == 'ok', res.message\n")
    assert _loaded_after(code, {"scipy"}) == []
