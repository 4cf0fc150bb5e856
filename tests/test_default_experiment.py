"""Each FMU's own default experiment (modelDescription ``DefaultExperiment``) runs to its stop
time with the default parameters, in fmpy's ``simulate_fmu``.

The start values of the FMUs are the paper's baseline run; the stop time used to be 10 s, and
at 9.946 s the front magnet of the baseline train passed the guideway's ``roughness_end``
(181.7 m): the guideway refused the step (fmi2Discard) and ``simulate_fmu`` ended early
without an error. The stop time is now the baseline run's end (9.914 s).
"""

import numpy as np
import pytest

from maglev import config, scenario

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description, simulate_fmu  # noqa: E402

NAMES = ("vehicle", "guideway", "controller", "pid")


@pytest.fixture(scope="module")
def baseline():
    return scenario.build(config.load(None, []))


def _stop(path):
    return float(read_model_description(str(path)).defaultExperiment.stopTime)


def _train_inputs(sc, t_end):
    """fmpy input signals of the guideway: the baseline train's magnets (positions, linear in
    time, so fmpy's linear interpolation is exact) pressing with their static weight."""
    t = np.array([0.0, t_end])
    pos = sc.positions(t)
    weights = np.tile(sc.train.car.static_magnet_loads(), sc.train.n_cars)     # [N]
    fields = [("time", "f8")] + [(f"position_{k + 1}", "f8") for k in range(pos.shape[1])] \
        + [(f"force_{k + 1}", "f8") for k in range(pos.shape[1])]
    sig = np.zeros(2, dtype=fields)
    sig["time"] = t
    for k in range(pos.shape[1]):
        sig[f"position_{k + 1}"] = pos[:, k]
        sig[f"force_{k + 1}"] = weights[k]
    return sig


def test_the_default_experiment_is_the_baseline_run(fmus, baseline):
    for name in NAMES:
        md = read_model_description(str(fmus[name]))
        ex = md.defaultExperiment
        assert float(ex.startTime) == 0.0 and float(ex.stepSize) == 1e-3
        assert float(ex.stopTime) == pytest.approx(baseline.t_end, rel=1e-12), name


@pytest.mark.parametrize("name", NAMES)
def test_each_fmu_alone_reaches_its_default_stop_time(fmus, baseline, name):
    """``simulate_fmu`` with nothing but the FMU's defaults (and, for the guideway, the
    default train on its ports) ends at the declared stop time."""
    path = fmus[name]
    stop = _stop(path)
    kw = {"input": _train_inputs(baseline, stop)} if name == "guideway" else {}
    res = simulate_fmu(str(path), output_interval=1e-3, **kw)
    assert res["time"][-1] == pytest.approx(stop, abs=1e-9), name
    if name == "vehicle":
        # the car at its start values: on the baseline's track, at the nominal gap
        np.testing.assert_allclose(res["position_1"][-1], baseline.positions(stop)[0],
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(res["airgap_1"], baseline.train.car.z0, rtol=0, atol=1e-9)
    if name == "guideway":
        # the train crossed all six girders: every one deflected under it
        for m in range(1, 7):
            assert res[f"midspan_{m}"].max() > 1e-4, m


def test_beyond_the_default_stop_the_profile_ends(fmus, baseline):
    """The margin is real: the guideway under the same train stops short of the former 10 s
    stop (its front magnet reaches roughness_end = 181.7 m at 9.946 s)."""
    res = simulate_fmu(str(fmus["guideway"]), stop_time=10.0, output_interval=1e-3,
                       input=_train_inputs(baseline, 10.0))
    assert _stop(fmus["guideway"]) < res["time"][-1] < 9.95
