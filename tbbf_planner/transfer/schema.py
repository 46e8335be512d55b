"""A JSON Schema of transfer problem files, for editors that check YAML against one.

Generated with pydantic (``TypeAdapter(...).json_schema()``) from the problem's own settings dataclasses
(:class:`~tbbf_planner.transfer.problem.Limits`, :class:`~tbbf_planner.transfer.problem.Tolerances`,
:class:`~tbbf_planner.transfer.problem.KnotConfig`, their docstrings as descriptions) and the layout of
the file below, then tightened with the loader's own constants: no unknown keys, the ranges of
:data:`~tbbf_planner.transfer.problem_checks.SETTING_RANGES` (limits, tolerances, knots), the known tasks,
the generator's durations, non-negative seeds, indices and frames, the new poses' ranges, each back-end's
options (:data:`~tbbf_planner.transfer.options.BACKEND_OPTIONS`), exactly one of ``new_poses`` /
``new_scene`` / ``new_image``. The loader (:mod:`tbbf_planner.transfer.problem`) stays the authority: the schema cannot
see whether objects, files and segment indices exist, a task's own shortest duration, or a limits file's
joint ranges (which bound ``limits.joint_margin``).

``python -m tbbf_planner.transfer.schema [OUT.json]`` writes it (to stdout without a path); a YAML file
names it on its first line with ``# yaml-language-server: $schema=PATH``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict, TypeAdapter

from tbbf_planner.data.tasks import TASKS
from tbbf_planner.scene import SCENARIOS
from tbbf_planner.transfer.options import BACKEND_OPTIONS, option_schema
from tbbf_planner.transfer.problem import BACKENDS, PROBLEM_FORMAT, PROBLEM_KEYS, KnotConfig, Limits, Tolerances
from tbbf_planner.transfer.problem_checks import POSE_XY_MAX, POSE_YAW_MAX, SETTING_RANGES, demo_duration_range

__all__ = ["problem_json_schema", "write_problem_json_schema", "main"]

_FORBID = ConfigDict(extra="forbid")

# The file's layout as dataclasses for pydantic (stdlib dataclasses; a field with a default is optional).


@dataclass(kw_only=True)
class DemoGenerate:
    """A generated demonstration (regenerated deterministically from these)."""

    __pydantic_config__ = _FORBID
    task: Literal[tuple(TASKS)]  # type: ignore[valid-type]
    scenario: Literal[SCENARIOS] = "sim"  # type: ignore[valid-type]
    seed: int = 0
    index: int = 0
    duration: float = 60.0


@dataclass(kw_only=True)
class DemoFromGenerator:
    __pydantic_config__ = _FORBID
    generate: DemoGenerate


@dataclass(kw_only=True)
class DemoFromFile:
    """A demonstration ``.npz`` file, relative to the problem file."""

    __pydantic_config__ = _FORBID
    file: str


@dataclass(kw_only=True)
class SegmentEntry:
    """A therblig (code such as ``G``, or name) over frames ``[start, stop)``, acting on ``object``."""

    __pydantic_config__ = _FORBID
    therblig: str | int
    start: int
    stop: int
    object: str | None = None


@dataclass(kw_only=True)
class Predict:
    """Segments predicted by a segmentation checkpoint (null: the shipped default)."""

    __pydantic_config__ = _FORBID
    predict: str | None


@dataclass(kw_only=True)
class Backend:
    __pydantic_config__ = _FORBID
    name: Literal[BACKENDS] = "casadi"  # type: ignore[valid-type]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class ProblemFile:
    """A transfer problem file (:mod:`tbbf_planner.transfer.problem`)."""

    __pydantic_config__ = _FORBID
    format: Literal[PROBLEM_FORMAT] = PROBLEM_FORMAT  # type: ignore[valid-type]
    demo: DemoFromFile | DemoFromGenerator
    segments: Literal["from_demo", "predict"] | Predict | list[SegmentEntry] = "from_demo"
    bindings: dict[int, str | None] = field(default_factory=dict)
    new_poses: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    new_scene: str | None = None
    new_image: str | dict[str, str] | None = None
    limits: Limits = field(default_factory=Limits)
    tolerances: Tolerances = field(default_factory=Tolerances)
    knots: KnotConfig = field(default_factory=KnotConfig)
    backend: Backend = field(default_factory=Backend)


def _tighten(defs: dict[str, Any]) -> None:
    """The settings dataclasses as the loader reads them (no unknown keys, their ranges), the generator
    spec's and the segments' ranges, and each back-end's options."""
    for cls in (Limits, Tolerances, KnotConfig):
        d = defs[cls.__name__]
        d["additionalProperties"] = False
        for f in fields(cls):
            prop = d["properties"][f.name]
            if prop.get("type") in ("integer", "number"):
                prop["minimum"], prop["maximum"] = SETTING_RANGES[cls.__name__][f.name]
    gen = defs["DemoGenerate"]["properties"]
    gen["seed"]["minimum"] = gen["index"]["minimum"] = 0
    gen["duration"]["minimum"], gen["duration"]["maximum"] = demo_duration_range()
    for k in ("start", "stop"):
        defs["SegmentEntry"]["properties"][k]["minimum"] = 0
    casadi = {"properties": {"name": {"const": "casadi"}, "options": _options_schema("casadi")}}
    drake = {"required": ["name"], "properties": {"name": {"const": "drake"}, "options": _options_schema("drake")}}
    defs["Backend"]["anyOf"] = [casadi, drake]


def _options_schema(backend: str) -> dict[str, Any]:
    return {"type": "object", "additionalProperties": False,
            "properties": {k: option_schema(v) for k, v in BACKEND_OPTIONS[backend].items()}}


def problem_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a problem file."""
    schema = TypeAdapter(ProblemFile).json_schema()
    _tighten(schema["$defs"])
    props = schema["properties"]
    if set(props) != set(PROBLEM_KEYS):
        raise AssertionError(f"the schema's keys {sorted(props)} are not the loader's {sorted(PROBLEM_KEYS)}")
    # exactly one of new_poses / new_scene / new_image, none with a default
    props["new_poses"]["description"] = "object -> [x m, y m, yaw rad]; objects not named keep their demo pose"
    props["new_scene"] = {"title": "New Scene", "type": "string",
                          "description": "a scene JSON file (relative to the problem file) with the new poses"}
    image = {"type": "string", "description": "an RGB-D image of the new scene (a tbbf.scene_image .npz, or an RGB "
                                              "PNG with <stem>_depth.png; relative to the problem file)"}
    props["new_image"] = {"title": "New Image", "description": "the new scene's image, registered first",
                          "anyOf": [image, {"type": "object", "additionalProperties": False, "required": ["file"],
                                            "properties": {"file": image,
                                                           "corrector": {"enum": ["local", "llm", "none"],
                                                                         "default": "local"}}}]}
    props["bindings"]["propertyNames"] = {"pattern": "^[0-9]+$"}
    for item, lim in zip(props["new_poses"]["additionalProperties"]["prefixItems"],
                         (POSE_XY_MAX, POSE_XY_MAX, POSE_YAW_MAX)):
        item["minimum"], item["maximum"] = -lim, lim
    schema["oneOf"] = [{"required": ["new_poses"]}, {"required": ["new_scene"]}, {"required": ["new_image"]}]
    schema["title"] = "tbbf transfer problem"
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


def write_problem_json_schema(path: str | Path) -> Path:
    """Write :func:`problem_json_schema` to ``path`` (atomically)."""
    from tbbf_planner.io import write_json

    return write_json(path, problem_json_schema())


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args:
        print(write_problem_json_schema(args[0]))
    else:
        print(json.dumps(problem_json_schema(), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
