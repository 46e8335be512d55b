"""The one YAML reader (:mod:`tbbf_planner.yaml_io`): YAML 1.2 scalars, duplicate keys, unreadable files —
and the readers that use it (problem files, robot limits, robot description)."""

from pathlib import Path

import pytest
import yaml

from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.robot import PandaLimits
from tbbf_planner.robot.description import ROBOT_YAML, load_description
from tbbf_planner.robot.limits import LIMITS_YAML
from tbbf_planner.yaml_io import load_yaml, parse_yaml

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, value", [
    ("1.0e6", 1e6), ("1e6", 1e6), ("-2E-3", -2e-3), ("+1.5e+2", 150.0), (".5", 0.5), ("5.", 5.0),
    ("1.0", 1.0), (".inf", float("inf")), ("-.Inf", float("-inf")),
    ("010", 10), ("0x1F", 31), ("0o17", 15), ("-7", -7), ("+3", 3),
    ("true", True), ("False", False), ("yes", "yes"), ("no", "no"), ("on", "on"), ("off", "off"),
    ("1:30", "1:30"), ("2024-01-01", "2024-01-01"), ("~", None), ("null", None), ("abc", "abc"),
    ("'1e6'", "1e6"),
])
def test_scalars_are_read_as_written(text, value):
    assert parse_yaml(f"a: {text}") == {"a": value}
    assert type(parse_yaml(f"a: {text}")["a"]) is type(value)


def test_nan_is_a_float():
    v = parse_yaml("a: .nan")["a"]
    assert isinstance(v, float) and v != v


def test_duplicate_keys_name_the_key_and_lines():
    with pytest.raises(ValidationError, match=r"duplicate key 'b' at line 3, column 3 \(first at line 2, column 3\)"):
        parse_yaml("a:\n  b: 1\n  b: 2\n", file="x.yaml")
    with pytest.raises(ModelError, match="duplicate key 1"):
        parse_yaml("{1: a, 1: b}", error=ModelError)
    assert parse_yaml("base: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 3\n")["d"] == {"x": 3, "y": 2}


def test_unreadable_files(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_bytes(b"a: 1\x00\x01")
    with pytest.raises(ValidationError, match="binary file") as info:
        load_yaml(p)
    assert info.value.file == str(p)
    p.write_bytes(b"a: \xff\xfe")
    with pytest.raises(ModelError, match="not UTF-8"):
        load_yaml(p, error=ModelError)
    p.write_text("a: [1, 2\nb: 3\n")
    with pytest.raises(ValidationError, match=r"not valid YAML at line \d+, column \d+"):
        load_yaml(p)
    p.write_text("[" * 20000 + "]" * 20000)
    with pytest.raises(ValidationError, match="YAML"):
        load_yaml(p)
    with pytest.raises(ValidationError, match="no such file"):
        load_yaml(tmp_path / "none.yaml")
    p.write_bytes(b"\xef\xbb\xbfa: 1\n")  # a UTF-8 byte-order mark
    assert load_yaml(p) == {"a": 1}


def test_every_yaml_file_of_the_repository_reads_as_before():
    """The bundled files have no YAML 1.1 quirk: the strict reader gives what safe_load gives."""
    files = sorted((ROOT / "models").rglob("*.yaml")) + sorted((ROOT / "problems").rglob("*.yaml"))
    assert len(files) >= 15
    for f in files:
        assert load_yaml(f) == yaml.safe_load(f.read_text()), f


def test_limits_and_description_readers_use_it(tmp_path):
    text = LIMITS_YAML.read_text()
    dup = tmp_path / "limits_dup.yaml"
    dup.write_text(text + "\njoints: {}\n")
    with pytest.raises(ModelError, match="duplicate key 'joints'"):
        PandaLimits.load(dup)
    binary = tmp_path / "limits_bin.yaml"
    binary.write_bytes(b"\x00\x01\x02")
    with pytest.raises(ModelError, match="binary"):
        PandaLimits.load(binary)
    desc = tmp_path / "robot.yaml"
    desc.write_text(ROBOT_YAML.read_text() + "\narm_joints: []\n")
    with pytest.raises(ModelError, match="duplicate key 'arm_joints'"):
        load_description(desc)
