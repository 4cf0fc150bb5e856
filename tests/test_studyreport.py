"""The report's reasons for a finding that is not reproduced, on made-up study results: each
reason is measured (the girder-only DMF is computed from the case's configuration), not a
fixed sentence."""

from orchestrator.studies import studyreport as R


def _agg(study, series_values, metric="airgap_max_mm"):
    return [{"study": study, "series": s, "x": str(x), "metric": metric, "mean": v,
             "band_lo": v, "band_hi": v, "n": 1, "n_ok": 1}
            for s, pts in series_values.items() for x, v in pts]


def _find(found, start):
    return next(f for f in found if f["finding"].startswith(start))


def test_dmf_above_limit_is_explained_by_the_girder_alone():
    # the row as results.csv gives it back: strings; only the keys that differ from the defaults
    row = {"key": "k1", "study": "span-length", "series": "L = 40 m", "x": "120.0", "seed": "1",
           "status": "ok", "dmf_max": "1.133", "config.guideway.span_m": "40.0",
           "config.train.speed_kmh": "120.0", "config.guideway.rigid": "False"}
    agg = (_agg("span-length", {"L = 25 m": [(120, 5.0)], "L = 40 m": [(120, 4.9)]})
           + _agg("span-length", {"L = 25 m": [(120, 1.04)], "L = 40 m": [(120, 1.133)]},
                  "dmf_max"))
    found = R.findings(agg, [row], None)
    dmf = _find(found, "DMF stays below 1.1")
    assert dmf["status"] == "not reproduced"
    # 1.114: the girder alone (tests/test_moving_force.py checks it against Fryba's series)
    assert "1.114 against the run's 1.133" in dmf["why"]
    assert "86 % of the run's dynamic increment" in dmf["why"]
    span = _find(found, "Span length")
    assert span["status"] == "not reproduced"           # the DMF, the gaps are within 20 %
    assert "DMF: the same girder" in span["why"] and "spread over the series" not in span["why"]
    # the two findings share one solve per girder and speed
    cache = {}
    first = R.girder_only_dmf([row], cache=cache)
    assert len(cache) == 1 and R.girder_only_dmf([row], cache=cache) == first


def test_spread_reason_lists_every_speed_and_the_seeds():
    agg = _agg("damping", {"0.5 %": [(40, 2.95), (60, 3.22)], "10 %": [(40, 2.59), (60, 3.16)]})
    agg += _agg("damping", {"0.5 %": [(40, 1.04), (60, 1.04)], "10 %": [(40, 1.03), (60, 1.03)]},
                "dmf_max")
    one = [{"study": "damping", "seed": "1", "status": "ok"}]
    f = _find(R.findings(agg, one, None), "Girder damping")
    assert f["status"] == "not reproduced"
    # (2.95 - 2.59) / 2.77 = 13.0 %, (3.22 - 3.16) / 3.19 = 1.9 %
    assert "13.0 % at 40, 1.9 % at 60 km/h" in f["why"]
    assert "one roughness realisation" in f["why"]
    four = [{"study": "damping", "seed": str(s), "status": "ok"} for s in (1, 2, 3, 4)]
    f = _find(R.findings(agg, four, None), "Girder damping")
    assert "on the mean over 4 roughness seeds" in f["why"]
    assert "one roughness realisation" not in f["why"]


def test_girder_only_dmf_skips_what_has_no_girder():
    rows = [{"key": "r", "study": "speed", "series": "x", "x": "120", "status": "ok",
             "dmf_max": "1.2", "config.guideway.rigid": "True"},
            {"key": "s", "study": "speed", "series": "x", "x": "120", "status": "ok",
             "dmf_max": "1.05"}]
    assert R.girder_only_dmf(rows) == []
    assert R._dmf_reason(rows) == R.UNEXPLAINED
