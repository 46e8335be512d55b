"""The transfer problem: a demonstration, its therblig segments, the objects' demo and new poses, limits,
tolerances and the back-end — a typed, validated model that loads from and saves to a small YAML file.

A problem file (every key but ``demo`` and ``new_poses``/``new_scene`` is optional)::

    demo:                          # exactly one of file / generate
      generate: {task: paper_stamping, scenario: com, seed: 0, index: 0, duration: 60.0}
      # file: demos/mine.npz       # relative to this YAML file
    segments: from_demo            # or a list of {therblig: G, start: 93, stop: 127, object: stamp},
                                   # or predict (the default segmenter; {predict: model.pt} for another):
                                   # objects bound by tbbf_planner.transfer.binding
    bindings: {2: stamp}           # segment index -> object (overrides the demo's labels)
    new_poses:                     # object -> [x m, y m, yaw rad]; objects not named keep their demo pose
      stamp: [0.45, -0.20, 0.3]
    # new_scene: scene.json        # alternatively a whole scene file (relative to this YAML file)
    limits: {joint_margin: 0.05, force_max: 50.0, ...}          # see :class:`Limits`
    tolerances: {keyframe_position: 0.001, ...}                 # see :class:`Tolerances`
    knots: {stride: 6, contact_stride: 3}                       # see :class:`KnotConfig`
    backend: {name: casadi, options: {max_iter: 300}}

Errors are :class:`tbbf_planner.errors.ValidationError` naming the file, the field and what was expected.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.therbligs import Segment, Therblig, validate_segments

__all__ = ["Limits", "Tolerances", "KnotConfig", "BackendConfig", "DemoSpec", "TransferProblem",
           "load_problem", "make_problem", "save_problem", "BACKENDS"]

log = logging.getLogger(__name__)

BACKENDS = ("casadi", "drake")
PROBLEM_FORMAT = "tbbf.transfer_problem"


def _num(value: Any, name: str, file, *, lo: float | None = None, hi: float | None = None,
         positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ValidationError(f"got {value!r}", file=file, field=name, expected="a finite number")
    v = float(value)
    if (positive and v <= 0) or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = "> 0" if positive else f"in [{lo}, {hi}]"
        raise ValidationError(f"got {v}", file=file, field=name, expected=f"a number {rng}")
    return v


def _from_mapping(cls, raw: Any, prefix: str, file):
    """A frozen dataclass of numbers from a mapping, with unknown keys and bad values named."""
    if raw is None:
        return cls()
    if not isinstance(raw, Mapping):
        raise ValidationError(f"got {type(raw).__name__}", file=file, field=prefix, expected="a mapping")
    names = {f.name for f in fields(cls)}
    for k in raw:
        if k not in names:
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"{prefix}.{k}",
                                  expected="one of " + ", ".join(sorted(names)))
    kw = {}
    for f in fields(cls):
        if f.name in raw:
            v = raw[f.name]
            if f.type in ("int",):
                if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                    raise ValidationError(f"got {v!r}", file=file, field=f"{prefix}.{f.name}",
                                          expected="an integer >= 1")
                kw[f.name] = v
            else:
                kw[f.name] = _num(v, f"{prefix}.{f.name}", file, lo=0.0)
    return cls(**kw)


@dataclass(frozen=True)
class Limits:
    """Limit families' settings (SI units).

    Attributes:
        file: a limits yaml (default ``models/panda/limits.yaml``, :class:`tbbf_planner.robot.PandaLimits`).
        joint_margin: rad kept inside each joint's position range.
        velocity_scale, acceleration_scale: fractions of the datasheet ``dq_max`` / ``ddq_max`` allowed at
            the demonstration's timing.
        torque_margin: fraction of ``tau_max`` kept free when producing the demonstration's wrench.
        force_max: N, the demonstrated contact force is clamped to this norm (the wrench scaled with it).
        manipulability_min: lower bound on Yoshikawa's ``sqrt(det(J Jᵀ))`` of the TCP Jacobian. Calibrated
            for the Panda on this model: over 5 000 uniformly sampled configurations the 1st / 5th / 50th
            percentiles are 0.0008 / 0.0024 / 0.031, and the generated 60-s expert demonstrations (three
            novel tasks, both scenarios) never go below 0.016; 0.005 lies between the near-singular tail
            and every demonstrated posture.
        clearance: m, the minimum distance between the arm's (and the held object's) collision spheres and
            the table or any object the segment does not act on.
        retreat_height, retreat_slope: after a Release the hand leaves the placed object upwards: over
            the first knots of the next transport, until the TCP has risen ``retreat_height`` m above the
            place pose, it stays within a cone of slope ``retreat_slope`` (sideways per backed-off
            metre, plus 5 mm; the retreat knots are bounded wherever they lie, so that the path to them
            keeps to the cone) above it — the open fingers, which straddle the object and which the
            sphere model does not hold, would otherwise sweep it off sideways. The cone is about the hand's
            approach axis at the place pose (vertical for a hand pointing down). 0 height: no retreat.
        retreat_finger_slope: the cone's slope along the fingers' closing axis (the hand's y axis),
            where the open fingers clear the object by about a centimetre: sideways by ``retreat_slope``
            there a finger caught a 30-g foam block standing 9 cm tall and knocked it over.
    """

    file: str | None = None
    joint_margin: float = 0.05
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    torque_margin: float = 0.1
    force_max: float = 50.0
    manipulability_min: float = 0.005
    clearance: float = 0.01
    retreat_height: float = 0.03
    retreat_slope: float = 0.5
    retreat_finger_slope: float = 0.15


@dataclass(frozen=True)
class Tolerances:
    """Pose tolerances: hard keyframes (Grasp approach/grasp, Release place, Use ends) and the Use / Grasp /
    Release path (m, rad). The path's 2 mm / 0.02 rad keep a press's depth and a flat tool flat on its
    surface (with 5 mm the optimiser shaved a 20-mm press to a hover above the pad, and with 0.05 rad it
    tilted a scrubbing brush onto one edge); the simulated force loop makes up the last millimetres."""

    keyframe_position: float = 0.001
    keyframe_rotation: float = 0.01
    path_position: float = 0.002
    path_rotation: float = 0.02


@dataclass(frozen=True)
class KnotConfig:
    """Which demonstration frames become optimisation knots: every ``stride``-th frame of free segments
    (Transport, Rest, Delay), every ``contact_stride``-th of Grasp, Use and Release; segment bounds and
    keyframes always."""

    stride: int = 6
    contact_stride: int = 3


@dataclass(frozen=True)
class BackendConfig:
    """``name``: ``"casadi"`` (IPOPT, exact derivatives) or ``"drake"`` (MathematicalProgram);
    ``options``: solver options (``max_iter``, ``tol``, ``print_level``, ``solver`` for drake:
    ``snopt`` or ``ipopt``)."""

    name: str = "casadi"
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class DemoSpec:
    """Where the demonstration comes from: a file (absolute, resolved against the problem file) or a
    generator spec ``{task, scenario, seed, index, duration}``."""

    file: str | None = None
    generate: Mapping[str, Any] | None = None

    def to_dict(self, base: Path | None = None) -> dict:
        if self.generate is not None:
            return {"generate": dict(self.generate)}
        p = Path(self.file)
        if base is not None:
            try:
                p = p.resolve().relative_to(base.resolve())
            except ValueError:
                p = p.resolve()
        return {"file": str(p)}


@functools.lru_cache(maxsize=8)
def _generated(task: str, scenario: str, seed: int, index: int, duration: float):
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration

    cfg = GeneratorConfig(duration=duration, render_image=False)
    return generate_demonstration(task, scenario, seed, index=index, config=cfg)


def _load_demo(spec: DemoSpec, file):
    from tbbf_planner.demo import Demonstration

    if spec.generate is not None:
        g = dict(spec.generate)
        allowed = {"task", "scenario", "seed", "index", "duration"}
        for k in g:
            if k not in allowed:
                raise ValidationError(f"unknown key {k!r}", file=file, field=f"demo.generate.{k}",
                                      expected="keys " + ", ".join(sorted(allowed)))
        if "task" not in g:
            raise ValidationError("missing task", file=file, field="demo.generate.task", expected="a task name")
        try:
            return _generated(str(g["task"]), str(g.get("scenario", "sim")), int(g.get("seed", 0)),
                              int(g.get("index", 0)), float(g.get("duration", 60.0)))
        except TbbfError as exc:
            raise ValidationError(str(exc), file=file, field="demo.generate") from None
    try:
        return Demonstration.load(spec.file)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file, field=f"demo.file ({spec.file})", expected=exc.expected) from None


@dataclass(frozen=True, eq=False)
class TransferProblem:
    """A validated transfer problem (build with :func:`load_problem` or :func:`make_problem`).

    Attributes:
        demo: the :class:`tbbf_planner.demo.Demonstration`; demo_spec: where it came from.
        segments: therblig segments over demonstration frames, each with the object it acts on.
        X_WO_demo, X_WO_new: object name -> ``(4, 4)`` pose in the demonstration's / the new scene.
        scene: the demonstration's :class:`tbbf_planner.scene.Scene` (object geometry, table).
        limits, tolerances, knots, backend: settings.
        source: the YAML file, for messages (None when built in code).
    """

    demo: Any
    demo_spec: DemoSpec
    segments: tuple[Segment, ...]
    X_WO_demo: Mapping[str, np.ndarray]
    X_WO_new: Mapping[str, np.ndarray]
    scene: Any
    limits: Limits = field(default_factory=Limits)
    tolerances: Tolerances = field(default_factory=Tolerances)
    knots: KnotConfig = field(default_factory=KnotConfig)
    backend: BackendConfig = field(default_factory=BackendConfig)
    source: str | None = None

    def with_backend(self, name: str, **options) -> TransferProblem:
        if name not in BACKENDS:
            raise ValidationError(f"got {name!r}", field="backend.name", expected=" or ".join(BACKENDS))
        return dataclasses.replace(self, backend=BackendConfig(name, dict(self.backend.options, **options)))

    def with_new_poses(self, poses: Mapping[str, Any]) -> TransferProblem:
        new = dict(self.X_WO_new)
        new.update(_parse_poses(poses, self.X_WO_demo, self.source, "new_poses"))
        return dataclasses.replace(self, X_WO_new=new)

    def panda_limits(self):
        from tbbf_planner.robot import PandaLimits

        return PandaLimits.load(self.limits.file)


def _parse_poses(raw: Any, known: Mapping[str, np.ndarray], file, name: str) -> dict[str, np.ndarray]:
    from tbbf_planner.scene import pose_from_xy_yaw

    if not isinstance(raw, Mapping):
        raise ValidationError(f"got {type(raw).__name__}", file=file, field=name,
                              expected="a mapping object -> [x, y, yaw]")
    out = {}
    for obj, v in raw.items():
        if obj not in known:
            raise ValidationError(f"unknown object {obj!r}", file=file, field=f"{name}.{obj}",
                                  expected="one of " + ", ".join(known))
        if isinstance(v, np.ndarray) and v.shape == (4, 4):
            out[obj] = np.asarray(v, dtype=float)
            continue
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 3:
            raise ValidationError(f"got {v!r}", file=file, field=f"{name}.{obj}", expected="[x m, y m, yaw rad]")
        x, y, yaw = (_num(c, f"{name}.{obj}", file) for c in v)
        out[obj] = pose_from_xy_yaw(x, y, yaw)
    return out


def predicted_segments(demo, model=None, file=None) -> tuple[Segment, ...]:
    """The demonstration's therbligs as the segmenter sees them (``model``: a checkpoint path, or None for
    the shipped default), each bound to the object it acts on (:func:`tbbf_planner.transfer.binding.bind_objects`);
    the demonstration's labels, if any, are not used."""
    from tbbf_planner.segmentation.inference import SegmentationStatus, segment
    from tbbf_planner.transfer.binding import bind_objects

    res = segment(demo, model)
    if res.status is not SegmentationStatus.OK:
        raise ValidationError(f"the segmenter failed: {res.message}", file=file, field="segments",
                              expected="a demonstration the segmenter can read, or segments given as a list")
    segs = bind_objects(res.segments, demo)
    log.info("segments predicted by %s: %d therbligs (%s)", res.model, len(segs),
             " ".join(sg.therblig.code for sg in segs))
    return tuple(segs)


def _segments(raw: Any, demo, file) -> tuple[Segment, ...]:
    if raw == "predict" or (isinstance(raw, Mapping) and set(raw) == {"predict"}):
        model = None
        if isinstance(raw, Mapping) and raw["predict"] is not None:
            model = Path(str(raw["predict"]))
            if file is not None and not model.is_absolute():
                model = Path(file).parent / model
            if not model.exists():
                raise ValidationError(f"no checkpoint at {model}", file=file, field="segments.predict",
                                      expected="a segmentation checkpoint (.pt), or null for the shipped default")
        return predicted_segments(demo, model, file)
    if raw is None or raw == "from_demo":
        segs = demo.segments
        if not segs:
            raise ValidationError("the demonstration has no labels", file=file, field="segments",
                                  expected="a list of segments, or a labelled demonstration")
    elif isinstance(raw, list):
        segs = []
        for i, d in enumerate(raw):
            if not isinstance(d, Mapping):
                raise ValidationError(f"got {d!r}", file=file, field=f"segments[{i}]",
                                      expected="{therblig, start, stop, object}")
            try:
                segs.append(Segment.from_dict(d))
            except ValidationError as exc:
                raise ValidationError(exc.message, file=file, field=f"segments[{i}]", expected=exc.expected,
                                      therblig=exc.therblig) from None
    else:
        raise ValidationError(f"got {raw!r}", file=file, field="segments",
                              expected="'from_demo', 'predict', {predict: CHECKPOINT} or a list")
    try:
        validate_segments(segs, demo.n_frames)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file, field=exc.field or "segments", frame=exc.frame,
                              therblig=exc.therblig, expected=exc.expected) from None
    return tuple(segs)


def _build(raw: Mapping[str, Any], file, base: Path) -> TransferProblem:
    from tbbf_planner.scene import Scene

    if not isinstance(raw, Mapping):
        raise ValidationError(f"top level is {type(raw).__name__}", file=file, expected="a mapping")
    known = {"format", "demo", "segments", "bindings", "new_poses", "new_scene", "limits", "tolerances",
             "knots", "backend"}
    for k in raw:
        if k not in known:
            raise ValidationError(f"unknown key {k!r}", file=file, field=k, expected="one of " + ", ".join(sorted(known)))
    d = raw.get("demo")
    if not isinstance(d, Mapping) or (("file" in d) == ("generate" in d)):
        raise ValidationError(f"got {d!r}", file=file, field="demo",
                              expected="a mapping with exactly one of 'file' (path) or 'generate' ({task, ...})")
    if "file" in d:
        if not isinstance(d["file"], str):
            raise ValidationError(f"got {d['file']!r}", file=file, field="demo.file", expected="a path")
        spec = DemoSpec(file=str((base / d["file"]).resolve()))
    else:
        if not isinstance(d["generate"], Mapping):
            raise ValidationError(f"got {d['generate']!r}", file=file, field="demo.generate",
                                  expected="{task, scenario, seed, index, duration}")
        spec = DemoSpec(generate=dict(d["generate"]))
    demo = _load_demo(spec, file)
    segs = list(_segments(raw.get("segments"), demo, file))
    scene = demo.scene_obj()
    if scene is None:
        raise ValidationError("the demonstration has no scene", file=file, field="demo",
                              expected="a demonstration with scene_json (object poses)")
    X_demo = {o.name: o.X_WO for o in scene.objects}
    b = raw.get("bindings") or {}
    if not isinstance(b, Mapping):
        raise ValidationError(f"got {b!r}", file=file, field="bindings", expected="a mapping segment index -> object")
    for k, obj in b.items():
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(segs):
            raise ValidationError(f"segment index {k!r}", file=file, field=f"bindings.{k}",
                                  expected=f"an integer 0..{len(segs) - 1}")
        if obj is not None and obj not in X_demo:
            raise ValidationError(f"unknown object {obj!r}", file=file, field=f"bindings.{k}",
                                  expected="one of " + ", ".join(X_demo))
        segs[k] = dataclasses.replace(segs[k], obj=obj)
    for i, s in enumerate(segs):
        if s.obj is not None and s.obj not in X_demo:
            raise ValidationError(f"segment acts on unknown object {s.obj!r}", file=file, field=f"segments[{i}]",
                                  therblig=s.therblig.code, expected="one of " + ", ".join(X_demo))
        if s.obj is None and s.therblig in (Therblig.GRASP, Therblig.RELEASE, Therblig.USE):
            raise ValidationError("a Grasp/Use/Release segment needs an object", file=file,
                                  field=f"bindings.{i}", therblig=s.therblig.code, expected="an object name")
    if ("new_poses" in raw) == ("new_scene" in raw):
        raise ValidationError("give exactly one of new_poses / new_scene", file=file, field="new_poses",
                              expected="'new_poses: {obj: [x, y, yaw]}' or 'new_scene: scene.json'")
    X_new = dict(X_demo)
    if "new_poses" in raw:
        X_new.update(_parse_poses(raw["new_poses"], X_demo, file, "new_poses"))
    else:
        path = base / str(raw["new_scene"])
        try:
            new_scene = Scene.load(path)
        except ValidationError as exc:
            raise ValidationError(exc.message, file=file, field=f"new_scene ({path})", expected=exc.expected) from None
        for o in new_scene.objects:
            if o.name in X_new:
                X_new[o.name] = o.X_WO
    be = raw.get("backend") or {}
    if not isinstance(be, Mapping):
        raise ValidationError(f"got {be!r}", file=file, field="backend", expected="{name, options}")
    name = be.get("name", "casadi")
    if name not in BACKENDS:
        raise ValidationError(f"got {name!r}", file=file, field="backend.name", expected=" or ".join(BACKENDS))
    opts = be.get("options") or {}
    if not isinstance(opts, Mapping):
        raise ValidationError(f"got {opts!r}", file=file, field="backend.options", expected="a mapping")
    lim_raw = dict(raw.get("limits") or {})
    lim_file = lim_raw.pop("file", None)
    limits = dataclasses.replace(_from_mapping(Limits, {k: v for k, v in lim_raw.items()}, "limits", file),
                                 file=None if lim_file is None else str((base / lim_file).resolve()))
    for key, lo, hi in (("torque_margin", 0.0, 0.95), ("velocity_scale", 1e-6, 1.0),
                        ("acceleration_scale", 1e-6, 1.0), ("force_max", 0.0, 1000.0),
                        ("retreat_slope", 1e-3, 10.0), ("retreat_finger_slope", 1e-3, 10.0)):
        _num(getattr(limits, key), f"limits.{key}", file, lo=lo, hi=hi)
    return TransferProblem(
        demo=demo, demo_spec=spec, segments=tuple(segs), X_WO_demo=X_demo, X_WO_new=X_new, scene=scene,
        limits=limits, tolerances=_from_mapping(Tolerances, raw.get("tolerances"), "tolerances", file),
        knots=_from_mapping(KnotConfig, raw.get("knots"), "knots", file),
        backend=BackendConfig(name, dict(opts)), source=None if file is None else str(file))


def load_problem(path: str | Path) -> TransferProblem:
    """Read and validate a problem YAML file.

    Raises:
        ValidationError: naming the file, the field and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise ValidationError("no such file", file=path, expected="a transfer problem .yaml")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValidationError(f"not valid YAML ({exc})", file=path) from None
    return _build(raw, path, path.parent)


def make_problem(demo, new_poses: Mapping[str, Any] | Any, *, segments=None, bindings=None,
                 limits: Limits | None = None, tolerances: Tolerances | None = None,
                 knots: KnotConfig | None = None, backend: str = "casadi", options=None,
                 demo_spec: DemoSpec | None = None) -> TransferProblem:
    """A problem from a demonstration in memory and the new object poses.

    Args:
        demo: a :class:`tbbf_planner.demo.Demonstration` with labels (or give ``segments``) and a scene.
        new_poses: object -> ``[x, y, yaw]`` (m, rad) or ``(4, 4)`` pose, or a :class:`tbbf_planner.scene.Scene`.
        segments: list of :class:`Segment` (default: the demonstration's labels and bindings), or
            ``"predict"`` for the default segmenter's (:func:`predicted_segments`).
        bindings: segment index -> object, overriding.
        demo_spec: where the demo came from, for :func:`save_problem` (default: its source file, if any).
    """
    from tbbf_planner.scene import Scene

    scene = demo.scene_obj()
    if scene is None:
        raise ValidationError("the demonstration has no scene", field="demo", expected="a scene (object poses)")
    X_demo = {o.name: o.X_WO for o in scene.objects}
    if isinstance(segments, str):
        segs = list(_segments(segments, demo, None))
    else:
        segs = list(segments) if segments is not None else list(_segments(None, demo, None))
    validate_segments(segs, demo.n_frames)
    for k, obj in (bindings or {}).items():
        segs[int(k)] = dataclasses.replace(segs[int(k)], obj=obj)
    X_new = dict(X_demo)
    if isinstance(new_poses, Scene):
        X_new.update({o.name: o.X_WO for o in new_poses.objects if o.name in X_demo})
    else:
        X_new.update(_parse_poses(new_poses, X_demo, None, "new_poses"))
    if demo_spec is None:
        m = demo.meta
        if demo.source is not None:
            demo_spec = DemoSpec(file=str(demo.source))
        elif "task" in m and "seed" in m:
            demo_spec = DemoSpec(generate={"task": m["task"], "scenario": m.get("scenario", "sim"),
                                           "seed": int(m["seed"]), "index": int(m.get("index", 0)),
                                           "duration": float(m.get("config", {}).get("duration", 60.0))})
        else:
            demo_spec = DemoSpec()
    if backend not in BACKENDS:
        raise ValidationError(f"got {backend!r}", field="backend", expected=" or ".join(BACKENDS))
    return TransferProblem(demo=demo, demo_spec=demo_spec, segments=tuple(segs), X_WO_demo=X_demo,
                           X_WO_new=X_new, scene=scene, limits=limits or Limits(),
                           tolerances=tolerances or Tolerances(), knots=knots or KnotConfig(),
                           backend=BackendConfig(backend, dict(options or {})))


def _xy_yaw(X: np.ndarray) -> list[float]:
    return [round(float(X[0, 3]), 6), round(float(X[1, 3]), 6), round(float(math.atan2(X[1, 0], X[0, 0])), 6)]


def problem_to_dict(problem: TransferProblem, base: Path | None = None) -> dict:
    """The YAML mapping of ``problem`` (only the objects that moved are listed under ``new_poses``)."""
    if problem.demo_spec.file is None and problem.demo_spec.generate is None:
        raise ValidationError("the demonstration has neither a file nor a generator spec", field="demo",
                              expected="save the demonstration first, or build the problem from a file")
    moved = {k: _xy_yaw(X) for k, X in problem.X_WO_new.items()
             if not np.allclose(X, problem.X_WO_demo[k], atol=1e-9)}
    demo_segs = problem.demo.segments
    out: dict[str, Any] = {"format": PROBLEM_FORMAT, "demo": problem.demo_spec.to_dict(base)}
    if list(problem.segments) != list(demo_segs):
        out["segments"] = [s.to_dict() for s in problem.segments]
    out["new_poses"] = moved
    defaults = {"limits": Limits(), "tolerances": Tolerances(), "knots": KnotConfig()}
    for key, dflt in defaults.items():
        cur = getattr(problem, key)
        diff = {f.name: getattr(cur, f.name) for f in fields(cur) if getattr(cur, f.name) != getattr(dflt, f.name)}
        if diff:
            out[key] = diff
    out["backend"] = {"name": problem.backend.name, "options": dict(problem.backend.options)}
    return out


def save_problem(problem: TransferProblem, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``problem`` as a YAML problem file (atomic; refuses to overwrite unless asked)."""
    from tbbf_planner.demo import atomic_write_bytes

    path = Path(path)
    text = yaml.safe_dump(problem_to_dict(problem, path.parent), sort_keys=False)
    return atomic_write_bytes(path, text.encode(), overwrite=overwrite)
