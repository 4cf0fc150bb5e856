"""The calibration machinery (issue 10, item 5): the ``calibrate`` study's cases, the four
targets judged on result rows, and the module constants a candidate sets on a worker.

Pure functions on hand-made rows (closed forms worked out in the comments); no case runs
here: the calibration itself is measured by ``benchmarks/calibrate.py`` and ``study
calibrate`` (docs/studies.md, "Calibration").
"""

import math

import pytest

from maglev import config
from maglev import roughness
from orchestrator.studies import calibration
from orchestrator.studies import cases as studies
from orchestrator.studies.plan import plan, project_version
from orchestrator.studies.workers import _patched


def _row(series, x, gap, dmf=None, status="ok"):
    return {"study": "calibrate", "series": series, "x": x, "status": status,
            "airgap_max_mm": gap, "dmf_max": "" if dmf is None else dmf}


def test_calibrate_study_cases_and_shared_keys():
    """Per-series x values: 6 rigid speeds, 3 deflection-only, DR 1800/2000/2200 at 110 km/h,
    DR 3000 at 40 and 60: 14 cases; the 6 + 3 rigid and deflection-only cases are the speed
    study's (the same keys, run once); the study is not part of ``all``."""
    base = config.load(None, [])
    v = project_version()
    cal = plan("calibrate", base, version=v)
    assert [(c["series"], c["x"]) for c in cal][6:] == [
        ("deflection only", 40), ("deflection only", 60), ("deflection only", 80),
        ("DR 1800", 110), ("DR 2000", 110), ("DR 2200", 110), ("DR 3000", 40), ("DR 3000", 60)]
    assert len(cal) == 14
    speed = {c["key"] for c in plan("speed", base, version=v)}
    assert len({c["key"] for c in cal} & speed) == 9
    assert "calibrate" not in studies.ALL
    assert cal[9]["config"]["guideway"]["deflection_ratio"] == 1800.0
    with pytest.raises(Exception, match="x_values"):
        plan("calibrate", base, {"calibrate": {"series": [{"label": "a", "set": {},
                                                            "x_values": []}]}}, version=v)


def test_targets_on_hand_made_rows():
    """Rigid 2.0 / 2.4 / 2.2 mm at 20 / 60 / 120 km/h: max / min 1.2. Deflection only 1.0 /
    2.0 / 3.0 mm at 40 / 60 / 80 km/h against rigid interpolated to 2.2 / 2.4 / 2.3333: the
    difference -1.2, -0.4, +0.6667 changes sign at 60 + 20 * 0.4 / 1.0667 = 67.5 km/h. The
    gap at 110 km/h 4.3 / 4.1 / 3.9 mm at DR 1800 / 2000 / 2200: 4 mm halfway between 2000
    and 2200 in gap, log-interpolated DR sqrt(2000 * 2200) = 2097.6. DMF max 1.12: not met."""
    rows = [_row("roughness only", 20, 2.0), _row("roughness only", 60, 2.4),
            _row("roughness only", 120, 2.2),
            _row("deflection only", 40, 1.0, 1.05), _row("deflection only", 60, 2.0, 1.04),
            _row("deflection only", 80, 3.0, 1.03),
            _row("DR 1800", 110, 4.3, 1.02), _row("DR 2000", 110, 4.1, 1.02),
            _row("DR 2200", 110, 3.9, 1.02), _row("DR 3000", 40, 3.0, 1.12),
            {"study": "speed", "series": "roughness only", "x": 40, "status": "ok",
             "airgap_max_mm": 9.0, "dmf_max": ""}]          # another study's row: ignored
    t = {r["target"]: r for r in calibration.evaluate(rows)}
    assert t["flat"]["value"] == pytest.approx(1.2, rel=1e-12) and t["flat"]["ok"]
    assert t["crossover"]["value"] == pytest.approx(60 + 20 * 0.4 / (2 / 3 + 0.4), rel=1e-12)
    assert t["crossover"]["ok"]
    assert t["dr"]["value"] == pytest.approx(math.sqrt(2000 * 2200), rel=1e-9) and t["dr"]["ok"]
    assert t["dmf"]["value"] == 1.12 and t["dmf"]["ok"] is False
    # DR 2200 above the limit: not met; a failed DR 1800 probe counts as beyond it
    rows2 = [r for r in rows if r["series"] not in ("DR 1800", "DR 2200")] + [
        _row("DR 1800", 110, None, status="failed"), _row("DR 2200", 110, 4.05)]
    t2 = {r["target"]: r for r in calibration.evaluate(rows2)}
    assert t2["dr"]["ok"] is False and t2["dr"]["value"] is None
    # nothing run: not measured, never "met"
    assert all(r["ok"] is None for r in calibration.evaluate([]))
    assert "**met**" in "\n".join(calibration.markdown(calibration.evaluate(rows)))


def test_targets_on_the_mean_over_seeds():
    """With --seeds the gap targets use the mean at each speed and DR: seed 1 alone has no
    crossover (deflection 1.0 / 2.0 / 3.0 against rigid 3.2 mm everywhere), seed 2's rigid
    track is 1.2 mm: the mean 2.2 mm is crossed at 60 + 20 * 0.2 / 1.0 = 64 km/h. DR: seed 1
    4.3 / 3.9, seed 2 4.1 / 3.7 mm at DR 1800 / 2200: means 4.2 / 3.8, 4 mm halfway."""
    rows = []
    for seed, rigid, (g18, g22) in ((1, 3.2, (4.3, 3.9)), (2, 1.2, (4.1, 3.7))):
        rows += [dict(_row("roughness only", x, rigid), seed=seed) for x in (20, 60, 120)]
        rows += [dict(_row("deflection only", x, g), seed=seed)
                 for x, g in ((40, 1.0), (60, 2.0), (80, 3.0))]
        rows += [dict(_row("DR 1800", 110, g18), seed=seed), dict(_row("DR 2200", 110, g22), seed=seed)]
    t = {r["target"]: r for r in calibration.evaluate(rows)}
    assert t["crossover"]["value"] == pytest.approx(64.0, rel=1e-12) and t["crossover"]["ok"]
    assert t["dr"]["value"] == pytest.approx(math.sqrt(1800 * 2200), rel=1e-9)
    assert "the mean over 2 roughness seeds" in t["flat"]["measured"]
    one = {r["target"]: r for r in calibration.evaluate([r for r in rows if r["seed"] == 1])}
    assert one["crossover"]["ok"] is False
    assert "roughness seeds" not in one["flat"]["measured"]
    # the band: seed 1 alone has no crossover, seed 2 crosses its 1.2 mm at 40 km/h (the
    # deflection gap 1.0 there is below it, 2.0 at 60 above: 40 + 20 * 0.2 / 1.0 = 44 km/h)
    assert t["crossover"]["band"] == pytest.approx((44.0, 44.0), rel=1e-12)
    assert t["crossover"]["met_alone"] == 0
    assert ("on each seed alone 44-44 (1 of 2 seeds give one), met on 0 of 2 seeds alone"
            in t["crossover"]["measured"])
    # DR: seed 1 4.3 / 3.9 -> 4 mm at 3/4 of the log step, seed 2 4.1 / 3.7 at 1/4
    lo, hi = (math.exp(math.log(1800) + u * math.log(2200 / 1800)) for u in (0.25, 0.75))
    assert t["dr"]["band"] == pytest.approx((lo, hi), rel=1e-9) and t["dr"]["met_alone"] == 2


def test_dmf_target_on_the_mean_over_seeds():
    """The DMF of DR 3000 at 40 km/h is 1.08 on seed 1 and 1.11 on seed 2: the mean 1.095
    meets the target, with the band 1.080-1.110 and one seed of two meeting it alone."""
    rows = [dict(_row("DR 3000", 40, 3.0, dmf), seed=seed)
            for seed, dmf in ((1, 1.08), (2, 1.11))]
    rows += [dict(_row("DR 3000", 60, 3.0, 1.05), seed=seed) for seed in (1, 2)]
    t = {r["target"]: r for r in calibration.evaluate(rows)}["dmf"]
    assert t["value"] == pytest.approx(1.095, rel=1e-12) and t["ok"] is True
    assert t["band"] == pytest.approx((1.08, 1.11), rel=1e-12) and t["met_alone"] == 1
    assert "max 1.095 (DR 3000, 40 km/h) over 2 cases" in t["measured"]
    assert "on each seed alone 1.080-1.110, met on 1 of 2 seeds alone" in t["measured"]


def test_crossover_edges():
    """No crossing in the range gives None; deflection above roughness from the lowest
    common speed gives that speed."""
    import numpy as np
    x = np.array([40.0, 60.0, 80.0])
    assert calibration.crossover(x, np.array([1.0, 1.5, 2.0]), x, np.full(3, 3.0)) is None
    assert calibration.crossover(x, np.array([3.5, 4.0, 5.0]), x, np.full(3, 3.0)) == 40.0


def test_patched_constants_are_restored():
    """A candidate's constants are set for one case and restored after it, also when the
    patch itself is refused halfway."""
    w0 = roughness.FRA_WHITE_ABOVE
    undo = _patched({"maglev.roughness.FRA_WHITE_ABOVE": 0.5})
    assert roughness.FRA_WHITE_ABOVE == 0.5
    undo()
    assert roughness.FRA_WHITE_ABOVE == w0
    with pytest.raises(ValueError, match="has no"):
        _patched({"maglev.roughness.FRA_WHITE_ABOVE": 0.5, "maglev.roughness.NOPE": 1})
    assert roughness.FRA_WHITE_ABOVE == w0
    with pytest.raises(ValueError, match="only maglev"):
        _patched({"os.sep": "x"})
