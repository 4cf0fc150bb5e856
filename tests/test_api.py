"""The Python API (docs/api.md): the numbers of the commands, the result objects, bad input
refused by name, the in-process components only by name, no global state of the caller."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import orchestrator
from maglev.errors import ConfigError, ParameterError

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"train.cars": 1, "guideway.girders": 1, "guideway.lead_in_m": 20,
         "guideway.lead_out_m": 2, "guideway.modes_per_span": 2}


def test_import_orchestrator_is_light():
    """The names are imported when first used: ``import orchestrator`` loads no numerics,
    FMI, Dask or plotting library."""
    code = ("import sys, orchestrator\n"
            "print(sorted({k.split('.')[0] for k in sys.modules} & "
            "{'numpy', 'fmpy', 'dask', 'distributed', 'matplotlib'}))\n"
            "print(callable(orchestrator.simulate), 'simulate' in dir(orchestrator))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[:2] == ["[]", "True True"], p.stdout


def test_simulate_gives_the_numbers_of_the_run_command(fmus, tmp_path):
    """The same configuration through ``simulate`` and through ``python -m orchestrator run``:
    the same summary numbers (the same code path; equal to the last bit)."""
    folder = fmus["vehicle"].parent
    o = orchestrator.simulate(set={**SHORT, "train.speed_kmh": 80}, fmus=folder)
    p = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--out", str(tmp_path),
                        "--fmus", str(folder), "--set", "train.speed_kmh=80",
                        *[f"--set={k}={v}" for k, v in SHORT.items()]],
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    for k in ("airgap_max_mm", "dmf_max", "n_steps", "method", "current_peak_A"):
        assert o.summary[k] == s[k], k
    assert f"{o.airgap_max_mm:.3f} mm" in p.stdout


def test_outcome_holds_the_summary_the_series_the_files_and_a_figure(tmp_path):
    """Attributes from the summary and from the time series; ``write`` the run's file set;
    ``figure`` a matplotlib Figure drawn without pyplot (the caller's backend untouched)."""
    import matplotlib
    backend = matplotlib.get_backend()
    o = orchestrator.simulate(set=SHORT, fmus="in-process")
    assert o.ok and o.status == "ok" and o.summary["airgap_max_mm"] == o.airgap_max_mm
    assert o.airgap.shape == (len(o.time), 3) and o.time[0] == 0.0
    assert o.gap is o.airgap                     # the name before, a read-only alias
    assert "airgap_max_mm" in dir(o) and "airgap" in dir(o)
    with pytest.raises(AttributeError, match="neither a summary key nor a time series"):
        o.no_such_thing
    names = sorted(p.name for p in o.write(tmp_path / "r"))
    assert names == ["fig5.png", "summary.json", "timeseries.csv"]
    fig = o.figure()
    assert type(fig).__name__ == "Figure" and len(fig.axes) >= 3
    assert matplotlib.get_backend() == backend


def test_a_run_and_its_figure_leave_pyplot_and_the_backend_alone(tmp_path):
    """In a fresh interpreter (another test may have loaded pyplot): a run, its files and its
    figure import no pyplot and leave matplotlib's backend as the caller set it."""
    code = ("import sys, matplotlib\n"
            "matplotlib.use('svg')\n"
            "import orchestrator\n"
            f"o = orchestrator.simulate(set={SHORT!r}, fmus='in-process')\n"
            f"o.write({str(tmp_path / 'r')!r}); o.figure()\n"
            "print('matplotlib.pyplot' in sys.modules, matplotlib.get_backend())\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", "svg"], p.stdout


def test_reference_engine_is_the_reference_command():
    """``engine="reference"``: the monolithic solve, with the same summary keys; a master's
    option with it is refused by name."""
    o = orchestrator.simulate(set=SHORT, engine="reference")
    assert o.method == "monolithic" and o.ok
    with pytest.raises(ConfigError, match="method = 'loop' applies to engine='cosim' only"):
        orchestrator.simulate(set=SHORT, engine="reference", method="loop")


@pytest.mark.parametrize("kw, error, words", [
    (dict(engine="fast"), ConfigError, "engine = 'fast' is unknown; allowed: cosim, reference"),
    (dict(step=-1.0), ParameterError, "--step = -1 s is out of range; allowed (0, 0.1] s"),
    (dict(method="euler"), ConfigError, "--method 'euler' is unknown"),
    (dict(set={"train.speed_kmh": 900}), ParameterError, "train.speed_kmh = 900 km/h is out of range"),
    (dict(fmu_timeout=0.0), ParameterError, "--fmu-timeout = 0 s is out of range"),
])
def test_bad_input_is_refused_by_name(kw, error, words, tmp_path):
    with pytest.raises(error) as e:
        orchestrator.simulate(**{"fmus": "in-process", "out": tmp_path / "o", **kw})
    assert words in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "o").exists()


def test_in_process_components_only_by_name():
    """``cosimulate(sc)`` without FMUs is refused, not quietly run on the in-process
    components; ``fmus="in-process"`` asks for them."""
    from maglev import config, scenario
    from orchestrator.cosim.run import IN_PROCESS, cosimulate

    sc = scenario.build(config.load(None, [f"{k}={v}" for k, v in SHORT.items()]))
    with pytest.raises(ConfigError, match="fmus is not given"):
        cosimulate(sc)
    res, m, _ = cosimulate(sc, fmus=IN_PROCESS)
    assert res.status == "ok" and m.n_steps > 0


def test_the_caller_keeps_its_blas_threads():
    """One BLAS thread only inside the library's work (threadpoolctl): the caller's setting
    is the same after a run as before it."""
    from threadpoolctl import threadpool_info

    before = [(i["internal_api"], i["num_threads"]) for i in threadpool_info()]
    orchestrator.simulate(set=SHORT, fmus="in-process")
    assert [(i["internal_api"], i["num_threads"]) for i in threadpool_info()] == before


def test_set_as_a_dict_and_as_strings_is_the_same_configuration():
    from orchestrator.api import _set_items
    from maglev import config
    a = config.load(None, _set_items({"train.speed_kmh": 80, "vehicle.magnet": "nonlinear",
                                      "guideway.rigid": True}))
    b = config.load(None, ["train.speed_kmh=80", "vehicle.magnet=nonlinear",
                           "guideway.rigid=true"])
    assert a == b


# -- step_finished -------------------------------------------------------------------------
def _fmu_folder(fmus):
    return fmus["vehicle"].parent


@pytest.mark.parametrize("where", ["fmus", "in-process"])
def test_step_finished_sees_every_recorded_step_in_order(fmus, where):
    """The callback runs in this process (the FMUs step in a child: the values come over a
    pipe) after every accepted step: its times are the recorded samples after t = 0, in
    order, the last the run's end; its values are the samples' own (equal to the last bit:
    float64 both ways), read-only."""
    seen = []

    def collect(t, values):
        seen.append((t, values))            # returns None: goes on
        with pytest.raises(TypeError):
            values["airgap"] = None         # a read-only mapping ...
        assert not values["airgap"].flags.writeable     # ... of read-only arrays

    o = orchestrator.simulate(set=SHORT, fmus=_fmu_folder(fmus) if where == "fmus" else where,
                              step_finished=collect)
    assert o.ok, o.message
    times = [t for t, _ in seen]
    assert times == list(o.time[1:])
    assert times[-1] == o.simulated_time_s and all(np.diff(times) > 0)
    for name, series in (("airgap", o.airgap), ("current", o.current), ("midspan", o.midspan)):
        assert sorted(seen[0][1]) == ["airgap", "current", "midspan"]
        np.testing.assert_array_equal(np.array([v[name] for _, v in seen]), series[1:],
                                      err_msg=name)


@pytest.mark.parametrize("where", ["fmus", "in-process"])
def test_step_finished_returning_false_stops_the_run_there(fmus, where, tmp_path):
    """False at the first step that ends at t >= 1 s: the run stops after that step, marked
    interrupted with the time, its samples up to there kept, the files (``out`` and a later
    ``write``) consistent with them."""
    seen = []

    def until_one_second(t, values):
        seen.append(t)
        return t < 1.0

    o = orchestrator.simulate(set=SHORT, fmus=_fmu_folder(fmus) if where == "fmus" else where,
                              step_finished=until_one_second, out=tmp_path / "out")
    stop = seen[-1]
    assert stop >= 1.0 and all(t < 1.0 for t in seen[:-1])
    assert o.status == "interrupted" and o.summary["status"] == "interrupted"
    assert o.message == f"stopped by step_finished at t = {stop:.6g} s"
    assert list(o.time[1:]) == seen and o.time[-1] == stop == o.simulated_time_s
    assert o.n_steps == len(seen)
    assert o.dmf_max is None                # the train had not left the girder
    o.write(tmp_path / "later")
    for folder in ("out", "later"):
        s = json.loads((tmp_path / folder / "summary.json").read_text())
        assert s["status"] == "interrupted" and s["message"] == o.message
        rows = np.loadtxt(tmp_path / folder / "timeseries.csv", delimiter=",", skiprows=1)
        assert rows.shape[0] == len(o.time) and np.isfinite(rows).all()
        # timeseries.csv holds 9 significant digits (%.9g): half a unit of the 9th of 1.00...
        assert rows[-1, 0] == pytest.approx(stop, rel=5e-9)


@pytest.mark.parametrize("where", ["fmus", "in-process"])
def test_an_exception_in_step_finished_is_raised_by_simulate(fmus, where):
    class Mine(Exception):
        pass

    def fails(t, values):
        if t >= 0.5:
            raise Mine(f"at {t}")

    with pytest.raises(Mine, match="at 0.5"):
        orchestrator.simulate(set=SHORT, fmus=_fmu_folder(fmus) if where == "fmus" else where,
                              step_finished=fails)


def test_the_reference_draws_its_progress_bar(capsys):
    o = orchestrator.simulate(set=SHORT, engine="reference", progress=True)
    err = capsys.readouterr().err
    assert o.ok and f"{o.simulated_time_s:.2f}/{o.simulated_time_s:.2f} s simulated" in err, err


def test_step_finished_refused_where_it_does_not_apply():
    with pytest.raises(ConfigError) as e:
        orchestrator.simulate(set=SHORT, engine="reference", step_finished=lambda t, v: True)
    assert "step_finished applies to engine='cosim' only" in str(e.value)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="step_finished = 3 is not callable"):
        orchestrator.simulate(set=SHORT, fmus="in-process", step_finished=3)


def test_a_stop_before_a_failing_step_wins(fmus, faulty_fmu):
    """The controller FMU's voltage turns NaN in the step after t = 0.102 s (gauss-seidel at
    6 ms), and the callback says stop at 0.102 s: the run stops there, not failed (the step
    that fails is never tried)."""
    seen = []

    def until(t, values):
        seen.append(t)
        return t < 0.1

    o = orchestrator.simulate(set={**SHORT, "controller.parameters.fault": 1},
                              fmus=_fmu_folder(fmus), controller=str(faulty_fmu),
                              method="gauss-seidel", step=0.006, stability_check=False,
                              step_finished=until, notes=lambda note: None)
    assert o.status == "interrupted", o.message
    assert o.message == "stopped by step_finished at t = 0.102 s"
    assert o.time[-1] == pytest.approx(0.102, abs=1e-12) and len(o.time) == 18
    assert seen[-1] == o.time[-1]
    # without the stop the same run fails in that step
    o = orchestrator.simulate(set={**SHORT, "controller.parameters.fault": 1},
                              fmus=_fmu_folder(fmus), controller=str(faulty_fmu),
                              method="gauss-seidel", step=0.006, stability_check=False,
                              notes=lambda note: None)
    assert o.status == "failed" and "voltage_1 = nan" in o.message
