"""The girder table (maglev.girder_table): its two forms and a clear refusal of every bad entry."""

import tomllib

import pytest

from maglev.errors import ConfigError, DataFileError
from maglev.girder_table import girders_from_csv, girders_from_groups
from maglev.parameters import GirderParams, girder_EI

TOML = """
[[groups]]
count = 3
span_m = 25.0
[[groups]]
count = 2
span_m = 30.0
spans_per_girder = 2
EI_Nm2 = 1.2e10
mass_per_length_kg_m = 3500
damping_ratio = 0.02
[[groups]]
count = 1
span_m = 30.0
deflection_ratio = 2000
"""


def test_groups_give_the_girders_in_order():
    g = girders_from_groups(tomllib.loads(TOML)["groups"])
    assert len(g) == 6
    assert g[0] == g[2] == GirderParams(span_m=25.0)          # the uniform keys' defaults
    assert g[3] is g[4] and g[3].n_spans == 2 and g[3].EI == 1.2e10
    assert g[3].mass_per_length == 3500.0 and g[3].damping_ratio == 0.02
    assert g[3].deflection_ratio == pytest.approx(1.2e10 / girder_EI(30.0, 1.0), rel=1e-12)
    assert g[5] == GirderParams(span_m=30.0, deflection_ratio=2000.0)


def test_csv_gives_the_same_girders(tmp_path):
    f = tmp_path / "line.csv"
    f.write_text("# a mixed line\n"
                 "span_m,spans_per_girder,deflection_ratio,EI_Nm2,mass_per_length_kg_m,damping_ratio\n"
                 + "25,1,1500,,0,0.01\n" * 3
                 + "30,2,,1.2e10,3500,0.02\n" * 2
                 + "\n30,1,2000,,0,0.01  # over the road\n")
    assert girders_from_csv(f) == girders_from_groups(tomllib.loads(TOML)["groups"])


@pytest.mark.parametrize("group,message", [
    ({"count": 2}, r"guideway.groups\[2\]: span_m is required"),
    ({"count": 2, "span_m": 25.0, "span": 3}, r"guideway.groups\[2\]: unknown key 'span'; valid keys"),
    ({"count": 0, "span_m": 25.0}, r"guideway.groups\[2\].count = 0 is out of range; allowed \[1, 500\]"),
    ({"count": 2.5, "span_m": 25.0}, r"guideway.groups\[2\].count must be an integer, got 2.5"),
    ({"count": 2, "span_m": 4.0}, r"guideway.groups\[2\].span_m = 4 m is out of range; allowed \[5, 200\] m"),
    ({"count": 2, "span_m": 25.0, "spans_per_girder": 4}, r"spans_per_girder = 4 is out of range; allowed \[1, 3\]"),
    ({"count": 2, "span_m": 25.0, "deflection_ratio": 1500, "EI_Nm2": 1e11},
     r"guideway.groups\[2\]: give exactly one of deflection_ratio and EI_Nm2 \(both given\)"),
    ({"count": 2, "span_m": 25.0, "EI_Nm2": 1e8},
     r"EI_Nm2 = 1e\+08 N m\^2 gives the deflection ratio 21.39 for span_m = 25 m; allowed \[100, 20000\]"),
    ({"count": 2, "span_m": 25.0, "damping_ratio": "low"}, r"damping_ratio must be a finite number, got 'low'"),
    ({"count": 2, "span_m": 25.0, "mass_per_length_kg_m": 5.0},
     r"mass_per_length_kg_m = 5 kg/m is out of range; allowed \[10, 1e\+06\] kg/m, or 0 \(from Table 2\)"),
    ({"count": 500, "span_m": 25.0}, r"guideway.groups: 501 girders of 501 spans in all; allowed at most 500 girders"),
])
def test_a_bad_group_is_refused_in_one_line(group, message):
    groups = [{"count": 1, "span_m": 25.0}, group]
    with pytest.raises(ConfigError, match=message) as e:
        girders_from_groups(groups)
    assert "\n" not in str(e.value)


def test_spans_beyond_the_fmu_outputs_are_refused():
    with pytest.raises(ConfigError, match="250 girders of 750 spans in all; allowed at most 500 "
                                          "girders and 600 spans"):
        girders_from_groups([{"count": 250, "span_m": 25.0, "spans_per_girder": 3}])
    with pytest.raises(ConfigError, match="non-empty list"):
        girders_from_groups([])


@pytest.mark.parametrize("body,message", [
    ("span_m,deflection_ratio\n25,1500\n", "line 1: the header must be span_m,spans_per_girder,"),
    ("{h}\n25,1,1500,,0\n", "line 2: 5 columns; expected 6"),
    ("{h}\n25,1,abc,,0,0.01\n", "line 2: deflection_ratio = 'abc' is not a number"),
    ("{h}\n25,1,1500,,0,0.01\n25,1,,,0,0.01\n", "line 3: girder: give exactly one of"),
    ("{h}\n25,1,1500,,0,0.9\n", r"line 2: girder.damping_ratio = 0.9 is out of range; allowed \[0, 0.5\]"),
    ("{h}\n", "no girder"),
])
def test_a_bad_csv_line_is_refused_in_one_line(tmp_path, body, message):
    f = tmp_path / "t.csv"
    f.write_text(body.format(h="span_m,spans_per_girder,deflection_ratio,EI_Nm2,"
                                 "mass_per_length_kg_m,damping_ratio"))
    with pytest.raises(DataFileError, match=message) as e:
        girders_from_csv(f)
    assert str(e.value).startswith(f"girder table {f}") and "\n" not in str(e.value)
    with pytest.raises(DataFileError, match="not found"):
        girders_from_csv(tmp_path / "missing.csv")
