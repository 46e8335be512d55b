"""The problem files' JSON Schema: every shipped problem conforms, malformed ones do not.

``jsonschema`` is not a dependency, so :func:`_errors` checks the subset of JSON Schema the generated
schema uses, and fails on any keyword outside it (a schema it cannot check is an error, not a pass).
"""

import json
import re
from pathlib import Path

import pytest
import yaml

from tbbf_planner.transfer.problem import PROBLEM_KEYS
from tbbf_planner.transfer.schema import main, problem_json_schema

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
GEN = {"task": "paper_stamping", "scenario": "sim", "seed": 0, "index": 0, "duration": 60.0}

_ANNOTATIONS = {"$schema", "title", "description", "default", "$defs"}
_TYPES = {"object": dict, "array": list, "string": str, "null": type(None), "boolean": bool}


def _is(value, t: str) -> bool:
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, _TYPES[t])


def _errors(value, schema: dict, root: dict, where: str = "$") -> list[str]:
    unknown = set(schema) - _ANNOTATIONS - {
        "$ref", "type", "properties", "required", "additionalProperties", "propertyNames", "anyOf", "oneOf",
        "enum", "const", "items", "prefixItems", "minItems", "maxItems", "minimum", "exclusiveMinimum", "maximum",
        "pattern"}
    assert not unknown, f"the test's checker does not know {sorted(unknown)} (at {where})"
    if "$ref" in schema:
        return _errors(value, root["$defs"][schema["$ref"].rsplit("/", 1)[1]], root, where)
    out: list[str] = []
    if "type" in schema and not _is(value, schema["type"]):
        return [f"{where}: {value!r} is not of type {schema['type']}"]
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{where}: {value!r} not in {schema['enum']}")
    if "const" in schema and value != schema["const"]:
        out.append(f"{where}: {value!r} != {schema['const']!r}")
    if "minimum" in schema and _is(value, "number") and value < schema["minimum"]:
        out.append(f"{where}: {value} < {schema['minimum']}")
    if "exclusiveMinimum" in schema and _is(value, "number") and value <= schema["exclusiveMinimum"]:
        out.append(f"{where}: {value} <= {schema['exclusiveMinimum']}")
    if "maximum" in schema and _is(value, "number") and value > schema["maximum"]:
        out.append(f"{where}: {value} > {schema['maximum']}")
    if "pattern" in schema and isinstance(value, str) and not re.search(schema["pattern"], value):
        out.append(f"{where}: {value!r} does not match {schema['pattern']}")
    if "anyOf" in schema and all(_errors(value, s, root, where) for s in schema["anyOf"]):
        out.append(f"{where}: {value!r} matches none of anyOf")
    if "oneOf" in schema and sum(not _errors(value, s, root, where) for s in schema["oneOf"]) != 1:
        out.append(f"{where}: {value!r} does not match exactly one of oneOf")
    if isinstance(value, dict):
        value = {str(k): v for k, v in value.items()}  # YAML keys (bindings: {2: stamp}) are JSON strings
        props = schema.get("properties", {})
        out += [f"{where}: missing {k!r}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            if "propertyNames" in schema:
                out += _errors(k, schema["propertyNames"], root, f"{where}.{k} (name)")
            if k in props:
                out += _errors(v, props[k], root, f"{where}.{k}")
            elif schema.get("additionalProperties") is False:
                out.append(f"{where}: unknown key {k!r}")
            elif isinstance(schema.get("additionalProperties"), dict):
                out += _errors(v, schema["additionalProperties"], root, f"{where}.{k}")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            out.append(f"{where}: fewer than {schema['minItems']} items")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            out.append(f"{where}: more than {schema['maxItems']} items")
        prefix = schema.get("prefixItems", [])
        for i, v in enumerate(value):
            sub = prefix[i] if i < len(prefix) else schema.get("items")
            if sub is not None:
                out += _errors(v, sub, root, f"{where}[{i}]")
    return out


@pytest.fixture(scope="module")
def schema():
    return problem_json_schema()


def test_schema_is_json_with_the_loaders_keys(schema, tmp_path, capsys):
    assert schema["$schema"].endswith("2020-12/schema")
    assert set(schema["properties"]) == set(PROBLEM_KEYS)
    assert schema["$defs"]["Limits"]["properties"]["torque_margin"]["maximum"] == 0.95
    assert main([str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text()) == json.loads(json.dumps(schema))


def test_every_problem_file_conforms(schema):
    files = sorted(PROBLEMS.rglob("*.yaml"))
    assert len(files) >= 10
    for f in files:
        assert _errors(yaml.safe_load(f.read_text()), schema, schema) == [], f


@pytest.mark.parametrize("data", [
    {"new_poses": {}},
    {"demo": {"generate": GEN}},
    {"demo": {"generate": GEN}, "new_poses": {}, "new_scene": "s.json"},
    {"demo": {"generate": GEN}, "new_poses": {"stamp": [0.5, 0.1]}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"name": "gurobi"}},
    {"demo": {"generate": GEN}, "new_poses": {}, "limits": {"clearence": 0.1}},
    {"demo": {"generate": GEN}, "new_poses": {}, "limits": {"torque_margin": 1.5}},
    {"demo": {"generate": GEN}, "new_poses": {}, "knots": {"stride": 0}},
    {"demo": {"generate": GEN}, "new_poses": {}, "whatever": 1},
    {"demo": {"generate": dict(GEN, scenario="moon")}, "new_poses": {}},
    {"demo": {"generate": GEN}, "new_poses": {}, "segments": "guess"},
    {"demo": {"generate": GEN}, "new_poses": {}, "segments": [{"therblig": "R", "start": 0}]},
    {"demo": {"generate": GEN}, "new_poses": {}, "bindings": {"two": "stamp"}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"options": {"max_itr": 5}}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"options": {"max_iter": "abc"}}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"options": {"tol": 0}}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"options": {"ipopt": {"linear_solver": "ma27"}}}},
    {"demo": {"generate": GEN}, "new_poses": {}, "backend": {"name": "drake", "options": {"hessian": "exact"}}},
    {"demo": {"generate": GEN}, "new_poses": {}, "tolerances": {"keyframe_position": 1e6}},
    {"demo": {"generate": GEN}, "new_poses": {}, "limits": {"clearance": 5}},
    {"demo": {"generate": GEN}, "new_poses": {}, "knots": {"stride": 10000}},
    {"demo": {"generate": dict(GEN, seed=-1)}, "new_poses": {}},
    {"demo": {"generate": dict(GEN, seed=1.7)}, "new_poses": {}},
    {"demo": {"generate": dict(GEN, task="nope")}, "new_poses": {}},
    {"demo": {"generate": dict(GEN, duration=5.0)}, "new_poses": {}},
    {"demo": {"generate": GEN}, "new_poses": {"stamp": [0.5, 0.1, 90.0]}},
    {"demo": {"generate": GEN}, "new_poses": {}, "segments": [{"therblig": "R", "start": -1, "stop": 5}]},
])
def test_malformed_problems_do_not_conform(schema, data):
    assert _errors(data, schema, schema)


def test_well_formed_variants_conform(schema):
    for data in ({"demo": {"file": "d.npz"}, "new_scene": "s.json", "segments": {"predict": None}},
                 {"demo": {"generate": GEN}, "new_poses": {}, "segments": "predict", "bindings": {2: None},
                  "limits": {"file": "limits.yaml", "force_max": 30}, "backend": {"options": {"max_iter": 9}}},
                 {"demo": {"generate": GEN}, "new_poses": {},
                  "segments": [{"therblig": "G", "start": 0, "stop": 5, "object": "stamp"}]},
                 {"demo": {"generate": GEN}, "new_poses": {},
                  "backend": {"name": "drake", "options": {"solver": "snopt", "snopt": {"Major step limit": 2.0}}}},
                 {"demo": {"generate": GEN}, "new_poses": {},
                  "backend": {"options": {"tol": 1e-4, "ipopt": {"acceptable_tol": 1e-3}}}}):
        assert _errors(data, schema, schema) == [], data
