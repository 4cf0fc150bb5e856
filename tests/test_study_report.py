"""The report's reasons for a finding that is not reproduced, on made-up study results: each
reason is measured (the girder-only DMF is computed from the case's configuration), not a
fixed sentence."""

from orchestrator.studies import report as R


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


def _speed_rows(per_seed):
    """Rows of the speed study's rigid and deflection-only series, per seed: ``{seed:
    (rigid gaps, deflection gaps, deflection DMFs)}`` at 40, 60, 80 km/h."""
    rows = []
    for seed, (rigid, defl, dmf) in per_seed.items():
        for x, r, d, m in zip((40, 60, 80), rigid, defl, dmf):
            rows.append({"key": f"r{seed}{x}", "study": "speed", "series": "roughness only",
                         "x": x, "seed": seed, "status": "ok", "airgap_max_mm": r,
                         "dmf_max": ""})
            rows.append({"key": f"d{seed}{x}", "study": "speed", "series": "deflection only",
                         "x": x, "seed": seed, "status": "ok", "airgap_max_mm": d,
                         "dmf_max": m})
    return rows


def test_a_finding_flips_on_the_mean_over_seeds_and_shows_its_band():
    """Rigid track 2.0 mm at 40-80 km/h on both seeds. Deflection only, seed 1: 1.0 / 1.5 /
    2.1 mm, crossing 2.0 at 60 + 20 * 0.5 / 0.6 = 76.7 km/h (outside 50-70: not reproduced
    on seed 1 alone); seed 2: 1.0 / 2.3 / 2.6 mm, at 40 + 20 * 1.0 / 1.3 = 55.4 km/h; the
    mean 1.0 / 1.9 / 2.35 mm at 60 + 20 * 0.1 / 0.45 = 64.4 km/h: reproduced on the mean,
    band [55-77]. DMF at 80 km/h 1.08 and 1.11: the mean 1.095 < 1.1 reproduced, band
    [1.080-1.110]; seed 2 alone is above the limit."""
    from orchestrator.studies.store import aggregate

    rows = _speed_rows({1: ((2.0,) * 3, (1.0, 1.5, 2.1), (1.02, 1.05, 1.08)),
                        2: ((2.0,) * 3, (1.0, 2.3, 2.6), (1.02, 1.05, 1.11))})
    agg = aggregate(rows)
    mean = R.findings(agg, rows, None)
    cross = _find(mean, "Roughness dominates")
    assert cross["status"] == "reproduced"
    assert "64 [55-77] km/h" in cross["measured"], cross["measured"]
    assert "the criterion holds on 1 of 2 seeds alone" in cross["measured"]
    dmf = _find(mean, "DMF stays below 1.1")
    assert dmf["status"] == "reproduced"
    assert "1.095 [1.080-1.110]" in dmf["measured"], dmf["measured"]
    flat = _find(mean, "On rigid rough track")
    assert "max/min 1.00 [1.00-1.00]" in flat["measured"]
    # one seed alone: judged on that profile, no band
    one = [r for r in rows if r["seed"] == 1]
    cross1 = _find(R.findings(aggregate(one), one, None), "Roughness dominates")
    assert cross1["status"] == "not reproduced"
    assert "77 km/h" in cross1["measured"] and "[" not in cross1["measured"]
    two = [r for r in rows if r["seed"] == 2]
    assert _find(R.findings(aggregate(two), two, None), "DMF stays")["status"] == "not reproduced"


def test_report_says_what_the_band_is(tmp_path):
    """report.md states that the findings are judged on the mean and what ``[lo-hi]`` is."""
    from orchestrator.studies.store import aggregate

    rows = _speed_rows({1: ((2.0,) * 3, (1.0, 1.5, 2.1), (1.02, 1.05, 1.08)),
                        2: ((2.0,) * 3, (1.0, 2.3, 2.6), (1.02, 1.05, 1.11))})
    agg = aggregate(rows)
    p = tmp_path / "report.md"
    R.write_report(p, "speed", rows, agg, R.findings(agg, rows, None), [], [], 2)
    text = p.read_text()
    assert "2 roughness seeds each" in text
    assert "judged on the mean over the roughness seeds" in text
    assert "min-max over the seeds" in text and "64 [55-77] km/h" in text


def test_a_case_failed_on_every_seed_leaves_the_findings_judged_on_the_rest():
    """A speed-study case that failed on both seeds (deflection only at 80 km/h) and a
    continuity case missing at the top speed (3-span at 140 km/h): the findings are written,
    judged at the x the series share (the crossing of the example above on 40-60 km/h is
    not reached: "no speed"; the continuity at 120 km/h, the highest speed all three girders
    have) instead of the report failing on series of unequal length."""
    from orchestrator.studies.store import aggregate

    rows = _speed_rows({1: ((2.0,) * 3, (1.0, 1.5, 2.1), (1.02, 1.05, 1.08)),
                        2: ((2.0,) * 3, (1.0, 2.3, 2.6), (1.02, 1.05, 1.11))})
    for r in rows:
        if r["series"] == "deflection only" and r["x"] == 80:
            r.update(status="failed", airgap_max_mm="", dmf_max="", message="stopped")
    for seed in (1, 2):
        for kind, gaps in (("simple", (3.0, 4.0)), ("2-span continuous", (2.8, 3.5)),
                           ("3-span continuous", (2.6, None))):
            for x, g in zip((120, 140), gaps):
                rows.append({"key": f"c{seed}{kind}{x}", "study": "continuity", "series": kind,
                             "x": x, "seed": seed, "status": "ok" if g else "failed",
                             "airgap_max_mm": g if g else "", "dmf_max": ""})
    agg = aggregate(rows)
    found = R.findings(agg, rows, None)
    cross = _find(found, "Roughness dominates")
    assert cross["status"] == "not reproduced"
    assert "no speed of the study" in cross["measured"]
    assert "40: 1.00/2.00, 60: 1.90/2.00 mm" in cross["measured"], cross["measured"]
    cont = _find(found, "Continuous girders")
    assert cont["status"] == "reproduced"
    assert cont["measured"].startswith("at 120 km/h: simple 3.00"), cont["measured"]
