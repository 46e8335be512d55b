"""The checks of a problem file's raw mapping (:mod:`tbbf_planner.transfer.problem`) before anything is
generated or loaded: types, finite numbers, physically sensible ranges, and the solver options
(:mod:`tbbf_planner.transfer.options`).

The ranges: :data:`SETTING_RANGES` (limits, tolerances, knots), :data:`POSE_XY_MAX` and :data:`POSE_YAW_MAX`
(new poses), :func:`demo_duration_range` and non-negative integer seeds and indices (generated
demonstrations); a limits file's joint ranges bound ``limits.joint_margin`` (:func:`check_joint_margin`).
Every error is a :class:`tbbf_planner.errors.ValidationError` naming the file, the dotted field and what
was expected.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.data.tasks import TASKS
from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.scene import SCENARIOS
from tbbf_planner.transfer.options import check_options

__all__ = ["check_new_layout", "LIMIT_RANGES", "TOLERANCE_RANGES", "KNOT_RANGES", "SETTING_RANGES", "POSE_XY_MAX", "POSE_YAW_MAX",
           "DEMO_DURATION_MAX", "GENERATE_KEYS", "SEGMENT_KEYS", "demo_duration_range", "check_finite_tree",
           "check_mapping", "check_generate", "check_segment_entry", "check_bindings", "check_pose",
           "check_joint_margin", "check_problem_raw"]

#: :class:`~tbbf_planner.transfer.problem.Limits` field -> ``(lo, hi)`` (rad, fractions, N, m); the
#: joint margin is also held below half of each joint's range (:func:`check_joint_margin`).
LIMIT_RANGES: dict[str, tuple[float, float]] = {
    "joint_margin": (0.0, math.pi), "velocity_scale": (1e-6, 1.0), "acceleration_scale": (1e-6, 1.0),
    "torque_margin": (0.0, 0.95), "force_max": (0.0, 1000.0), "manipulability_min": (0.0, 0.15),
    "clearance": (0.0, 0.2), "retreat_height": (0.0, 0.3), "retreat_slope": (1e-3, 10.0),
    "retreat_finger_slope": (1e-3, 10.0)}
#: :class:`~tbbf_planner.transfer.problem.Tolerances` field -> ``(lo, hi)``: a position tolerance of
#: more than 5 cm or a rotation one of more than 0.5 rad no longer holds the pose.
TOLERANCE_RANGES: dict[str, tuple[float, float]] = {
    "keyframe_position": (0.0, 0.05), "keyframe_rotation": (0.0, 0.5), "path_position": (0.0, 0.05),
    "path_rotation": (0.0, 0.5)}
#: :class:`~tbbf_planner.transfer.problem.KnotConfig` field -> ``(lo, hi)`` frames (integers).
KNOT_RANGES: dict[str, tuple[int, int]] = {"stride": (1, 100), "contact_stride": (1, 100)}
#: settings class name -> its ranges
SETTING_RANGES: dict[str, Mapping[str, tuple[float, float]]] = {
    "Limits": LIMIT_RANGES, "Tolerances": TOLERANCE_RANGES, "KnotConfig": KNOT_RANGES}
#: m: the largest ``|x|``, ``|y|`` of a new pose (the table reaches about 1.1 m from the base; poses off
#: it are allowed, to show an unreachable layout)
POSE_XY_MAX = 3.0
#: rad: the largest ``|yaw|`` of a new pose, two turns (an angle in degrees is mostly more)
POSE_YAW_MAX = 4.0 * math.pi
#: s: the longest generated demonstration
DEMO_DURATION_MAX = 600.0
#: the keys of ``demo.generate``; of a segment entry
GENERATE_KEYS = ("task", "scenario", "seed", "index", "duration")
SEGMENT_KEYS = ("therblig", "start", "stop", "object")


def demo_duration_range(task: str | None = None) -> tuple[float, float]:
    """s: the durations the generator supports for ``task`` (None: for some task): long enough for each
    step of its script at a human's shortest duration within the busiest share of the recording
    (:class:`tbbf_planner.data.generator.GeneratorConfig`'s ``busy_fraction`` upper end, 0.95), at most
    :data:`DEMO_DURATION_MAX`."""
    names = [task] if task in TASKS else list(TASKS)
    lo = min(sum(s.duration[0] for s in TASKS[n].steps if s.optional <= 0) for n in names) / 0.95
    return float(math.ceil(lo)), DEMO_DURATION_MAX


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def check_finite_tree(raw: Any, file: str | Path | None, where: str = "") -> None:
    """Every number in ``raw`` (nested mappings and lists) is finite: NaN / Inf are named with their
    dotted field (aliased nodes visited once)."""
    seen: set[int] = set()
    stack: list[tuple[str, Any]] = [(where, raw)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, float) and not math.isfinite(node):
            raise ValidationError(f"got {node!r}", file=file, field=path or None, expected="a finite number")
        if isinstance(node, (Mapping, list, tuple)):
            if id(node) in seen:
                continue
            seen.add(id(node))
            items = node.items() if isinstance(node, Mapping) else enumerate(node)
            for k, v in items:
                sub = f"{path}[{k}]" if not isinstance(node, Mapping) else (f"{path}.{k}" if path else str(k))
                stack.append((sub, v))


def check_mapping(raw: Any, field: str, file: str | Path | None, expected: str = "a mapping") -> Mapping:
    """``raw`` if a mapping, ``{}`` for None (an absent or empty field)."""
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ValidationError(f"got {raw!r} ({type(raw).__name__})", file=file, field=field, expected=expected)
    return raw


def check_generate(g: Any, file: str | Path | None) -> dict[str, Any]:
    """A ``demo.generate`` mapping with every key checked, defaults filled in."""
    g = check_mapping(g, "demo.generate", file, "{task, scenario, seed, index, duration}")
    for k in g:
        if k not in GENERATE_KEYS:
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"demo.generate.{k}",
                                  expected="keys " + ", ".join(sorted(GENERATE_KEYS)))
    if "task" not in g:
        raise ValidationError("missing task", file=file, field="demo.generate.task", expected="a task name")
    out = {"task": g["task"], "scenario": g.get("scenario", "sim"), "seed": g.get("seed", 0),
           "index": g.get("index", 0), "duration": g.get("duration", 60.0)}
    if not isinstance(out["task"], str) or out["task"] not in TASKS:
        raise ValidationError(f"unknown task {out['task']!r}", file=file, field="demo.generate.task",
                              expected="one of " + ", ".join(TASKS))
    if out["scenario"] not in SCENARIOS:
        raise ValidationError(f"unknown scenario {out['scenario']!r}", file=file, field="demo.generate.scenario",
                              expected="one of " + ", ".join(SCENARIOS))
    for k in ("seed", "index"):
        if not _is_int(out[k]) or out[k] < 0:
            raise ValidationError(f"got {out[k]!r}", file=file, field=f"demo.generate.{k}",
                                  expected="an integer >= 0")
    lo, hi = demo_duration_range(out["task"])
    d = out["duration"]
    if not _is_num(d) or not math.isfinite(d) or not lo <= d <= hi:
        raise ValidationError(f"got {d!r}", file=file, field="demo.generate.duration",
                              expected=f"a number of seconds in [{lo:g}, {hi:g}] (what the generator supports "
                                       f"for {out['task']})")
    out["duration"] = float(d)
    return out


def check_segment_entry(d: Any, i: int, file: str | Path | None) -> None:
    """A ``segments[i]`` entry: ``{therblig, start, stop, object}``, integer frames, an object name."""
    where = f"segments[{i}]"
    if not isinstance(d, Mapping):
        raise ValidationError(f"got {d!r}", file=file, field=where, expected="{therblig, start, stop, object}")
    for k in d:
        if k not in SEGMENT_KEYS:
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"{where}.{k}",
                                  expected="keys " + ", ".join(SEGMENT_KEYS))
    for k in ("start", "stop"):
        if k in d and (not _is_int(d[k]) or d[k] < 0):
            raise ValidationError(f"got {d[k]!r}", file=file, field=f"{where}.{k}",
                                  expected="a frame index (an integer >= 0)")
    if "therblig" in d and (isinstance(d["therblig"], bool) or not isinstance(d["therblig"], (str, int))):
        raise ValidationError(f"got {d['therblig']!r}", file=file, field=f"{where}.therblig",
                              expected="a therblig code or name")
    if d.get("object") is not None and not isinstance(d["object"], str):
        raise ValidationError(f"got {d['object']!r}", file=file, field=f"{where}.object",
                              expected="an object name or null")


def check_bindings(raw: Any, file: str | Path | None) -> dict[int, str | None]:
    """A ``bindings`` mapping: integer segment indices -> object names (or null)."""
    raw = check_mapping(raw, "bindings", file, "a mapping segment index -> object")
    for k, v in raw.items():
        if not _is_int(k) or k < 0:
            raise ValidationError(f"segment index {k!r} ({type(k).__name__})", file=file, field=f"bindings.{k}",
                                  expected="an integer segment index >= 0")
        if v is not None and not isinstance(v, str):
            raise ValidationError(f"got {v!r}", file=file, field=f"bindings.{k}", expected="an object name or null")
    return dict(raw)


def check_pose(v: Any, field: str, file: str | Path | None) -> tuple[float, float, float]:
    """``[x m, y m, yaw rad]``: three finite numbers, ``|x|, |y| <=`` :data:`POSE_XY_MAX`, ``|yaw| <=``
    :data:`POSE_YAW_MAX`."""
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValidationError(f"got {v!r}", file=file, field=field, expected="[x m, y m, yaw rad]")
    out = []
    for c, name, lim in zip(v, ("x", "y", "yaw"), (POSE_XY_MAX, POSE_XY_MAX, POSE_YAW_MAX)):
        if not _is_num(c) or not math.isfinite(c) or abs(c) > lim:
            unit = "rad (radians, not degrees)" if name == "yaw" else "m"
            raise ValidationError(f"{name} is {c!r}", file=file, field=f"{field}[{len(out)}]",
                                  expected=f"[x m, y m, yaw rad] with a finite {name} in [{-lim:g}, {lim:g}] {unit}")
        out.append(float(c))
    return out[0], out[1], out[2]


def check_joint_margin(margin: float, limits_file: str | None, file: str | Path | None) -> None:
    """``margin`` (rad) below half of each joint's position range in the limits file (default
    ``models/panda/limits.yaml``), which must load."""
    from tbbf_planner.robot import PandaLimits

    try:
        lim = PandaLimits.load(limits_file)
    except ModelError as exc:
        raise ValidationError(exc.message, file=file, field=f"limits.file ({exc.file})",
                              expected=exc.expected or "a limits yaml") from None
    half = (lim.q_max - lim.q_min) / 2.0
    j = int(half.argmin())
    if margin >= half[j]:
        raise ValidationError(f"joint_margin {margin} rad is more than half the range of joint {j + 1} "
                              f"([{lim.q_min[j]:.4f}, {lim.q_max[j]:.4f}] rad)", file=file,
                              field="limits.joint_margin", expected=f"a margin < {half[j]:.4f} rad")


def check_problem_raw(raw: Mapping[str, Any], file: str | Path | None, base: Path | None = None) -> None:
    """The checks a problem file's mapping gets before its demonstration is generated or loaded: finite
    numbers, mappings where mappings belong, the generator spec, segment entries, bindings, new poses,
    the joint margin (its limits file resolved against ``base``) and the back-end's options."""
    check_finite_tree(raw, file)
    for key in ("tolerances", "knots"):
        check_mapping(raw.get(key), key, file)
    d = raw.get("demo")
    if isinstance(d, Mapping) and "generate" in d and "file" not in d:
        check_generate(d["generate"], file)
    if isinstance(raw.get("segments"), list):
        for i, entry in enumerate(raw["segments"]):
            check_segment_entry(entry, i, file)
    check_bindings(raw.get("bindings"), file)
    for obj, v in check_mapping(raw.get("new_poses"), "new_poses", file).items():
        check_pose(v, f"new_poses.{obj}", file)
    limits = check_mapping(raw.get("limits"), "limits", file)
    lf = limits.get("file")
    if lf is not None and not isinstance(lf, str):
        raise ValidationError(f"got {lf!r}", file=file, field="limits.file", expected="a path (string)")
    jm = limits.get("joint_margin")
    if _is_num(jm) and jm >= 0:
        check_joint_margin(jm, None if lf is None else str(((base or Path.cwd()) / lf).resolve()), file)
    be = check_mapping(raw.get("backend"), "backend", file, "{name, options}")
    for k in be:
        if k not in ("name", "options"):
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"backend.{k}", expected="name, options")
    check_options(be.get("name", "casadi"), check_mapping(be.get("options"), "backend.options", file), file=file)


def check_new_layout(scene, X_new: Mapping[str, np.ndarray], X_demo: Mapping[str, np.ndarray], task: str | None,
                      file) -> None:
    """The new layout is physically possible: every object on the table top, no two overlapping (but where
    the task itself rests one on the other); a finding names the moved object's ``new_poses`` entry."""
    from tbbf_planner.data.supports import task_supports

    layout = scene
    for name, X in X_new.items():
        if name in scene.object_names:
            layout = layout.with_object_pose(name, float(X[0, 3]), float(X[1, 3]), math.atan2(X[1, 0], X[0, 0]))
    found = layout.layout_problems(task_supports(task) if task in TASKS else ())
    if not found:
        return
    first = found[0]
    moved = [n for n in first.objects if not np.allclose(X_new[n], X_demo[n])] if all(
        n in X_new for n in first.objects) else []
    field = f"new_poses.{moved[0]}" if moved else first.field
    raise ValidationError(first.message + "".join(f"; {q.message}" for q in found[1:]), file=file, field=field,
                          expected=first.expected)
