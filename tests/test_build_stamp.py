"""The build stamp: FMUs built from other sources are found out of date and rebuilt."""

import json
import shutil

import pytest

from maglev.errors import ConfigError
from orchestrator.fmu.build import FMUS, STAMP, source_digest, stale_fmus
from orchestrator.fmu.build import fmu_paths


@pytest.fixture
def copied(fmus, tmp_path):
    """A copy of the session's FMU folder (FMUs and stamp), to tamper with."""
    src = fmus["vehicle"].parent
    dst = tmp_path / "fmus"
    shutil.copytree(src, dst)
    return dst


def test_a_fresh_build_is_current(copied):
    stamp = json.loads((copied / STAMP).read_text())
    assert set(stamp) == {ident for _, ident in FMUS.values()}
    assert set(stamp.values()) == {source_digest()}
    assert stale_fmus(copied) == []
    assert fmu_paths(copied, build_if_missing=False)["vehicle"] == copied / "MaglevVehicle.fmu"


def test_other_sources_or_a_missing_fmu_are_stale(copied):
    stamp = json.loads((copied / STAMP).read_text())
    stamp["MaglevVehicle"] = "0" * 16                 # built by another checkout
    (copied / STAMP).write_text(json.dumps(stamp))
    (copied / "MaglevPIDController.fmu").unlink()
    assert stale_fmus(copied) == ["vehicle", "pid"]
    with pytest.raises(ConfigError, match="vehicle, pid missing or out of date"):
        fmu_paths(copied, build_if_missing=False)


def test_unstamped_fmus_elsewhere_are_used_as_they_are(copied):
    # a folder of FMUs the user put together (not build/fmus): no stamp, nothing rebuilt
    (copied / STAMP).unlink()
    assert stale_fmus(copied) == []


def test_the_digest_follows_the_sources(monkeypatch, tmp_path):
    import orchestrator.fmu.build as b
    d0 = source_digest()
    fake = tmp_path / "maglev"
    shutil.copytree(b.MAGLEV_DIR, fake, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(b, "MAGLEV_DIR", fake)
    monkeypatch.setattr(b, "ROOT", tmp_path)
    scripts = {}
    for name, (script, ident) in FMUS.items():
        dst = tmp_path / "fmus" / script.parent.name / script.name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(script, dst)
        scripts[name] = (dst, ident)
    monkeypatch.setattr(b, "FMUS", scripts)
    slave = tmp_path / "fmus" / b.SLAVE_MODULE.name
    shutil.copy(b.SLAVE_MODULE, slave)
    monkeypatch.setattr(b, "SLAVE_MODULE", slave)
    assert source_digest() == d0                     # same files, same relative paths
    (fake / "vehicle.py").write_text((fake / "vehicle.py").read_text() + "\n# changed\n")
    assert source_digest() != d0
    d1 = source_digest()
    slave.write_text(slave.read_text() + "\n# changed\n")      # the shared slave module too
    assert source_digest() != d1
