"""Bad input at the command line: one clear line naming the problem, exit code 2, no traceback."""

import subprocess
import sys

import pytest

from maglev import config
from maglev.errors import ConfigError, ParameterError


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def assert_refused(proc, *words):
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr
    assert len(err.splitlines()) == 1, err          # one line
    for w in words:
        assert w in err, err


def test_unknown_key(tmp_path):
    assert_refused(run_cli("reference", "--set", "train.colour=red", "--out", str(tmp_path)),
                   "train.colour", "valid keys")


def test_unknown_key_in_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[guideway]\nspans = 2\n")
    assert_refused(run_cli("reference", str(cfg), "--out", str(tmp_path)), "guideway.spans")


@pytest.mark.parametrize("speed", ["0", "501", "-3"])
def test_speed_out_of_range(tmp_path, speed):
    assert_refused(run_cli("reference", "--set", f"train.speed_kmh={speed}", "--out", str(tmp_path)),
                   "train.speed_kmh", "(0, 500]")


def test_negative_mass(tmp_path):
    assert_refused(run_cli("reference", "--set", "guideway.mass_per_length_kg_m=-2840",
                           "--out", str(tmp_path)), "guideway.mass_per_length_kg_m")


def test_missing_roughness_file(tmp_path):
    missing = tmp_path / "nope.csv"
    assert_refused(run_cli("reference", "--set", f"roughness.file='{missing}'", "--out", str(tmp_path)),
                   "nope.csv")


def test_malformed_roughness_file(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x_m,z_m\n0,0\n1.25,abc\n2.5,0\n3.75,0\n5,0\n")
    assert_refused(run_cli("reference", "--set", f"roughness.file='{bad}'", "--out", str(tmp_path)),
                   "bad.csv")


def test_missing_config_file(tmp_path):
    assert_refused(run_cli("reference", str(tmp_path / "none.toml")), "none.toml")


def test_wrong_type_and_choice():
    with pytest.raises(ConfigError, match="train.cars"):
        config.load(None, ["train.cars=two"])
    with pytest.raises(ParameterError, match="train.load"):
        config.load(None, ["train.load='heavy'"])
    with pytest.raises(ParameterError, match="guideway.spans_per_girder"):
        config.load(None, ["guideway.spans_per_girder=4"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        config.load(None, ["train.speed_kmh"])


def test_file_then_set_precedence(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[train]\nspeed_kmh = 80\ncars = 1\n")
    c = config.load(cfg, ["train.speed_kmh=90"])
    assert c["train"]["speed_kmh"] == 90.0 and c["train"]["cars"] == 1
    assert c["guideway"]["girders"] == 6                 # untouched keys keep the baseline
