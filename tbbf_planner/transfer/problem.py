"""The transfer problem: a demonstration, its therblig segments, the objects' demo and new poses, limits,
tolerances and the back-end — a typed, validated model that loads from and saves to a small YAML file.

A problem file (every key but ``demo`` and ``new_poses``/``new_scene`` is optional)::

    demo:                          # exactly one of file / generate
      generate: {task: paper_stamping, scenario: com, seed: 0, index: 0, duration: 60.0}
      # file: demos/mine.npz       # relative to this YAML file
    segments: from_demo            # or a list of {therblig: G, start: 93, stop: 127, object: stamp},
                                   # or predict (the default segmenter; {predict: model.pt} for another;
                                   # needs a segmenter, see below): objects bound by
                                   # tbbf_planner.transfer.binding
    bindings: {2: stamp}           # segment index -> object (overrides the labels, the list, the binder)
    new_poses:                     # object -> [x m, y m, yaw rad]; objects not named keep their demo pose
      stamp: [0.45, -0.20, 0.3]
    # new_scene: scene.json        # alternatively a whole scene file (relative to this YAML file)
    # new_image: new.npz           # or an RGB-D image of the new scene: registered first (tbbf_planner.stages)
    limits: {joint_margin: 0.05, force_max: 50.0, ...}          # see :class:`Limits`
    tolerances: {keyframe_position: 0.001, ...}                 # see :class:`Tolerances`
    knots: {stride: 6, contact_stride: 3}                       # see :class:`KnotConfig`
    backend: {name: casadi, options: {max_iter: 300}}

A file becomes a :class:`TransferProblem` in steps: :func:`read_problem_spec` (the raw mapping),
:func:`problem_demo` (the demonstration), :func:`problem_segments` (segmentation: the file's segments, or
a segmenter's for ``predict``), :func:`bind_problem_segments` (binding,
:func:`tbbf_planner.transfer.binding.bind_segments`) and :func:`build_problem` (poses and settings,
validated). :func:`load_problem` runs them; :func:`tbbf_planner.stages.prepare_problem` runs them with the
shipped segmenter and saves each step's artefact. This module does not import the segmenter: a caller
injects one (``segmenter(demo, checkpoint or None) -> segments``). :func:`make_problem` builds a problem
from a demonstration in memory through the same binding and validation.

The file is read by :func:`tbbf_planner.yaml_io.load_yaml` (YAML 1.2 numbers such as ``1e-4``, duplicate
keys refused) and its mapping checked by :func:`tbbf_planner.transfer.problem_checks.check_problem_raw`
(types, finite numbers, physically sensible ranges, the back-end's options of
:mod:`tbbf_planner.transfer.options`) before the demonstration is generated or loaded. Errors are
:class:`tbbf_planner.errors.ValidationError` naming the file, the field and what was expected.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.therbligs import Segment, Therblig, validate_segments
from tbbf_planner.transfer.binding import Bindings, BindingSource, bind_segments
from tbbf_planner.transfer.options import check_options
from tbbf_planner.transfer.problem_checks import (LIMIT_RANGES, SETTING_RANGES, check_bindings, check_generate,
                                                  check_joint_margin, check_mapping, check_new_layout, check_pose,
                                                  check_problem_raw, check_segment_entry)
from tbbf_planner.yaml_io import load_yaml

if TYPE_CHECKING:
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.robot import PandaLimits
    from tbbf_planner.scene import Scene

__all__ = ["Limits", "Tolerances", "KnotConfig", "BackendConfig", "DemoSpec", "TransferProblem", "ProblemSpec",
           "SegmentsSpec", "Segmenter", "read_problem_spec", "problem_demo", "segments_spec", "check_segments",
           "given_segments", "problem_segments", "bind_problem_segments", "build_problem", "load_demo",
           "load_problem", "make_problem", "problem_to_dict", "save_problem", "BACKENDS", "PROBLEM_KEYS",
           "LIMIT_RANGES"]

BACKENDS = ("casadi", "drake")
PROBLEM_FORMAT = "tbbf.transfer_problem"
#: The top-level keys of a problem file.
PROBLEM_KEYS = ("format", "demo", "segments", "bindings", "new_poses", "new_scene", "new_image", "limits",
                "tolerances", "knots", "backend")

#: ``segmenter(demo, checkpoint or None) -> segments``: the therbligs of a demonstration (objects unset).
Segmenter = Callable[["Demonstration", Path | None], Sequence[Segment]]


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
    """A frozen dataclass of numbers from a mapping, with unknown keys and bad values named (ranges:
    :data:`~tbbf_planner.transfer.problem_checks.SETTING_RANGES`)."""
    if raw is None:
        return cls()
    if not isinstance(raw, Mapping):
        raise ValidationError(f"got {type(raw).__name__}", file=file, field=prefix, expected="a mapping")
    ranges = SETTING_RANGES[cls.__name__]
    names = {f.name for f in fields(cls)}
    for k in raw:
        if k not in names:
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"{prefix}.{k}",
                                  expected="one of " + ", ".join(sorted(names)))
    kw = {}
    for f in fields(cls):
        if f.name in raw:
            v = raw[f.name]
            lo, hi = ranges[f.name]
            if f.type in ("int",):
                if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                    raise ValidationError(f"got {v!r}", file=file, field=f"{prefix}.{f.name}",
                                          expected=f"an integer in [{lo}, {hi}]")
                kw[f.name] = v
            else:
                kw[f.name] = _num(v, f"{prefix}.{f.name}", file, lo=lo, hi=hi)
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
            narrower than ``retreat_slope``: there the open fingers clear the object by only about a
            centimetre.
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
    surface; the simulated force loop makes up the last millimetres."""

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
    ``snopt`` or ``ipopt``; each back-end's are listed in
    :data:`tbbf_planner.transfer.options.BACKEND_OPTIONS`)."""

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


def load_demo(spec: DemoSpec, file: str | Path | None = None) -> Demonstration:
    """The demonstration ``spec`` names: loaded from its file, or generated (cached per process)."""
    from tbbf_planner.demo import Demonstration

    if spec.generate is not None:
        g = check_generate(spec.generate, file)
        try:
            return _generated(g["task"], g["scenario"], g["seed"], g["index"], g["duration"])
        except TbbfError as exc:
            raise ValidationError(str(exc), file=file, field="demo.generate") from None
    try:
        return Demonstration.load(spec.file)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file, field=f"demo.file ({spec.file})", expected=exc.expected) from None


@dataclass(frozen=True, eq=False)
class TransferProblem:
    """A validated transfer problem (build with :func:`load_problem`, :func:`make_problem` or
    :func:`tbbf_planner.stages.prepare_problem`).

    Attributes:
        demo: the :class:`tbbf_planner.demo.Demonstration`; demo_spec: where it came from.
        segments: therblig segments over demonstration frames, each with the object it acts on.
        X_WO_demo, X_WO_new: object name -> ``(4, 4)`` pose in the demonstration's / the new scene.
        scene: the demonstration's :class:`tbbf_planner.scene.Scene` (object geometry, table).
        limits, tolerances, knots, backend: settings.
        source: the YAML file, for messages (None when built in code).
        perceived: the new poses were registered from an image; true_scene: the true new scene where known
            (the simulation and its criteria use it, :func:`tbbf_planner.pipeline.run_problem`).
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
    perceived: bool = False
    true_scene: Any = None

    def panda_limits(self) -> PandaLimits:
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
        if isinstance(v, np.ndarray):
            v = v.tolist()
        out[obj] = pose_from_xy_yaw(*check_pose(v, f"{name}.{obj}", file))
    return out


# ----------------------------------------------------------------------------- the steps of a problem file

@dataclass(frozen=True)
class ProblemSpec:
    """A problem file's raw mapping (top-level keys checked), the file (None for a mapping given in code)
    and the folder its relative paths are resolved against."""

    raw: Mapping[str, Any]
    file: str | None
    base: Path


@dataclass(frozen=True)
class SegmentsSpec:
    """The ``segments`` field: ``kind`` ``"from_demo"`` (the demonstration's labels), ``"list"``
    (``entries``, the file's own) or ``"predict"`` (a segmenter's, ``model`` the checkpoint or None for
    the shipped default)."""

    kind: str
    model: Path | None = None
    entries: tuple[Any, ...] = ()


def read_problem_spec(source: str | Path | Mapping[str, Any]) -> ProblemSpec:
    """The raw spec of a problem YAML file, or of a mapping in its format (paths relative to the working
    directory): its top level and what
    :func:`~tbbf_planner.transfer.problem_checks.check_problem_raw` checks before anything is generated.

    Raises:
        ValidationError: no such file, not a YAML text file (binary, not UTF-8, a syntax error: its line
            and column, a duplicate key), not a mapping, an unknown key, a value
            :func:`~tbbf_planner.transfer.problem_checks.check_problem_raw` refuses.
    """
    if isinstance(source, Mapping):
        raw, file, base = source, None, Path.cwd()
    else:
        path = Path(source)
        if not path.is_file():
            raise ValidationError("no such file", file=path, expected="a transfer problem .yaml")
        raw = load_yaml(path)
        file, base = str(path), path.parent
        if raw is None:
            raise ValidationError("the file is empty", file=file, expected="a mapping (see problems/)")
    if not isinstance(raw, Mapping):
        raise ValidationError(f"top level is {type(raw).__name__}", file=file, expected="a mapping")
    for k in raw:
        if k not in PROBLEM_KEYS:
            raise ValidationError(f"unknown key {k!r}", file=file, field=k,
                                  expected="one of " + ", ".join(sorted(PROBLEM_KEYS)))
    check_problem_raw(raw, file, base)
    return ProblemSpec(raw, file, base)


def problem_demo(spec: ProblemSpec) -> tuple[DemoSpec, Demonstration]:
    """The ``demo`` field: where the demonstration comes from, and the demonstration (generated ones cached)."""
    file = spec.file
    d = spec.raw.get("demo")
    if not isinstance(d, Mapping) or (("file" in d) == ("generate" in d)):
        raise ValidationError(f"got {d!r}", file=file, field="demo",
                              expected="a mapping with exactly one of 'file' (path) or 'generate' ({task, ...})")
    if "file" in d:
        if not isinstance(d["file"], str):
            raise ValidationError(f"got {d['file']!r}", file=file, field="demo.file", expected="a path")
        demo_spec = DemoSpec(file=str((spec.base / d["file"]).resolve()))
    else:
        if not isinstance(d["generate"], Mapping):
            raise ValidationError(f"got {d['generate']!r}", file=file, field="demo.generate",
                                  expected="{task, scenario, seed, index, duration}")
        demo_spec = DemoSpec(generate=dict(d["generate"]))
    return demo_spec, load_demo(demo_spec, file)


def segments_spec(raw: Any, file: str | Path | None = None, base: Path | None = None) -> SegmentsSpec:
    """Parse a ``segments`` field (None: ``from_demo``); a ``{predict: CHECKPOINT}`` is resolved against
    ``base`` and must exist."""
    if raw == "predict" or (isinstance(raw, Mapping) and set(raw) == {"predict"}):
        model = None
        if isinstance(raw, Mapping) and raw["predict"] is not None:
            model = Path(str(raw["predict"]))
            if base is not None and not model.is_absolute():
                model = base / model
            if not model.exists():
                raise ValidationError(f"no checkpoint at {model}", file=file, field="segments.predict",
                                      expected="a segmentation checkpoint (.pt), or null for the shipped default")
        return SegmentsSpec("predict", model)
    if raw is None or raw == "from_demo":
        return SegmentsSpec("from_demo")
    if isinstance(raw, list):
        return SegmentsSpec("list", entries=tuple(raw))
    raise ValidationError(f"got {raw!r}", file=file, field="segments",
                          expected="'from_demo', 'predict', {predict: CHECKPOINT} or a list")


def check_segments(segments: Sequence[Segment], demo: Demonstration, file: str | Path | None = None) -> tuple[Segment, ...]:
    """``segments`` if they cover the demonstration's frames contiguously (:func:`validate_segments`)."""
    segs = tuple(segments)
    try:
        validate_segments(segs, demo.n_frames)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file, field=exc.field or "segments", frame=exc.frame,
                              therblig=exc.therblig, expected=exc.expected) from None
    return segs


def given_segments(sspec: SegmentsSpec, demo: Demonstration, file: str | Path | None = None) -> tuple[Segment, ...]:
    """The segments of a ``from_demo`` or ``list`` field (checked), objects as given."""
    if sspec.kind == "from_demo":
        segs = demo.segments
        if not segs:
            raise ValidationError("the demonstration has no labels", file=file, field="segments",
                                  expected="a list of segments, or a labelled demonstration")
    elif sspec.kind == "list":
        segs = []
        for i, d in enumerate(sspec.entries):
            check_segment_entry(d, i, file)
            try:
                segs.append(Segment.from_dict(d))
            except ValidationError as exc:
                raise ValidationError(exc.message, file=file, field=f"segments[{i}]", expected=exc.expected,
                                      therblig=exc.therblig) from None
    else:
        raise ValidationError("segments: predict needs a segmenter", file=file, field="segments",
                              expected="a problem loaded with tbbf_planner.load_problem or "
                                       "tbbf_planner.stages.prepare_problem, which run the shipped segmenter "
                                       "(in code: segmenter=tbbf_planner.stages.mgsf_segmenter)")
    return check_segments(segs, demo, file)


def problem_segments(spec: ProblemSpec, demo: Demonstration, segmenter: Segmenter | None = None) -> tuple[Segment, ...]:
    """The segmentation step of a problem file: its ``segments`` field, running ``segmenter`` (called as
    ``segmenter(demo, checkpoint or None)``) only if it says ``predict``.

    Raises:
        ValidationError: a ``predict`` field and no ``segmenter`` (use :func:`tbbf_planner.load_problem`
            or :func:`tbbf_planner.stages.prepare_problem`), or segments that do not cover the demonstration.
    """
    sspec = segments_spec(spec.raw.get("segments"), spec.file, spec.base)
    if sspec.kind == "predict" and segmenter is not None:
        try:
            segs = segmenter(demo, sspec.model)
        except ValidationError as exc:
            if exc.file is not None:
                raise
            raise ValidationError(exc.message, file=spec.file, field=exc.field or "segments", frame=exc.frame,
                                  therblig=exc.therblig, expected=exc.expected) from None
        return check_segments(segs, demo, spec.file)
    return given_segments(sspec, demo, spec.file)


def bind_problem_segments(spec: ProblemSpec, demo: Demonstration, segments: Sequence[Segment], *,
                          scene: Scene | None = None) -> Bindings:
    """The binding step of a problem file: the objects its segments came with (the demonstration's labels,
    the file's list), the binding rule for predicted segments, then the file's ``bindings`` (which
    override); on ``scene`` (default: the demonstration's own)."""
    kind = segments_spec(spec.raw.get("segments"), spec.file, spec.base).kind
    origin = {"from_demo": BindingSource.LABELS, "list": BindingSource.FILE}.get(kind, BindingSource.GIVEN)
    return bind_segments(segments, demo, origin=origin, use_rule=kind == "predict",
                         overrides=check_bindings(spec.raw.get("bindings"), spec.file) or None, scene=scene, file=spec.file)


def build_problem(spec: ProblemSpec, demo_spec: DemoSpec, demo: Demonstration,
                  segments: Sequence[Segment]) -> TransferProblem:
    """The build step of a problem file: its new poses (or new scene), back-end, limits, tolerances and
    knots around the bound ``segments``, validated as :func:`make_problem` validates.

    Raises:
        ValidationError: naming the file, the field and what was expected.
    """
    from tbbf_planner.scene import Scene

    raw, file, base = spec.raw, spec.file, spec.base
    scene = _scene_of(demo, file)
    X_demo = {o.name: o.X_WO for o in scene.objects}
    if "new_image" in raw:  # tbbf_planner.stages.register_stage replaces it with the perceived new_poses
        raise ValidationError("new_image needs the registration step", file=file, field="new_image",
                              expected="the problem loaded with tbbf_planner.load_problem or prepare_problem")
    if ("new_poses" in raw) == ("new_scene" in raw):
        raise ValidationError("give exactly one of new_poses / new_scene", file=file, field="new_poses",
                              expected="'new_poses: {obj: [x, y, yaw]}' or 'new_scene: scene.json'")
    if "new_poses" in raw:
        new_poses: Any = _parse_poses(raw["new_poses"], X_demo, file, "new_poses")
    else:
        path = base / str(raw["new_scene"])
        try:
            new_poses = Scene.load(path)
        except ValidationError as exc:
            raise ValidationError(exc.message, file=file, field=f"new_scene ({path})", expected=exc.expected) from None
    be = check_mapping(raw.get("backend"), "backend", file, "{name, options}")
    opts = check_mapping(be.get("options"), "backend.options", file)
    lim_raw = dict(check_mapping(raw.get("limits"), "limits", file))
    lim_file = lim_raw.pop("file", None)
    if lim_file is not None and not isinstance(lim_file, str):
        raise ValidationError(f"got {lim_file!r}", file=file, field="limits.file", expected="a path (string)")
    limits = dataclasses.replace(_from_mapping(Limits, lim_raw, "limits", file),
                                 file=None if lim_file is None else str((base / lim_file).resolve()))
    return _assemble(demo, demo_spec, segments, new_poses, limits=limits,
                     tolerances=_from_mapping(Tolerances, raw.get("tolerances"), "tolerances", file),
                     knots=_from_mapping(KnotConfig, raw.get("knots"), "knots", file),
                     backend=BackendConfig(be.get("name", "casadi"), dict(opts)), file=file)


def _scene_of(demo, file):
    scene = demo.scene_obj()
    if scene is None:
        raise ValidationError("the demonstration has no scene", file=file, field="demo",
                              expected="a demonstration with scene_json (object poses)")
    return scene


def _assemble(demo, demo_spec: DemoSpec, segments: Sequence[Segment], new_poses: Any, *, limits: Limits,
              tolerances: Tolerances, knots: KnotConfig, backend: BackendConfig, file) -> TransferProblem:
    """The validation :func:`build_problem` and :func:`make_problem` share, and the problem."""
    from tbbf_planner.scene import Scene

    scene = _scene_of(demo, file)
    X_demo = {o.name: o.X_WO for o in scene.objects}
    segs = check_segments(segments, demo, file)
    for i, s in enumerate(segs):
        if s.obj is not None and s.obj not in X_demo:
            raise ValidationError(f"segment acts on unknown object {s.obj!r}", file=file, field=f"segments[{i}]",
                                  therblig=s.therblig.code, expected="one of " + ", ".join(X_demo))
        if s.obj is None and s.therblig in (Therblig.GRASP, Therblig.RELEASE, Therblig.USE):
            raise ValidationError("a Grasp/Use/Release segment needs an object", file=file,
                                  field=f"bindings.{i}", therblig=s.therblig.code, expected="an object name")
    X_new = dict(X_demo)
    if isinstance(new_poses, Scene):
        X_new.update({o.name: o.X_WO for o in new_poses.objects if o.name in X_demo})
    else:
        X_new.update(_parse_poses(new_poses, X_demo, file, "new_poses"))
    check_new_layout(scene, X_new, X_demo, demo.meta.get("task"), file)
    if backend.name not in BACKENDS:
        raise ValidationError(f"got {backend.name!r}", file=file, field="backend.name", expected=" or ".join(BACKENDS))
    options = check_options(backend.name, backend.options, file=file)
    check_joint_margin(_num(limits.joint_margin, "limits.joint_margin", file, lo=0.0), limits.file, file)
    limits = dataclasses.replace(_from_mapping(Limits, {k: v for k, v in dataclasses.asdict(limits).items()
                                                        if k != "file"}, "limits", file), file=limits.file)
    return TransferProblem(
        demo=demo, demo_spec=demo_spec, segments=segs, X_WO_demo=X_demo, X_WO_new=X_new, scene=scene,
        limits=limits, tolerances=_from_mapping(Tolerances, dataclasses.asdict(tolerances), "tolerances", file),
        knots=_from_mapping(KnotConfig, dataclasses.asdict(knots), "knots", file),
        backend=BackendConfig(backend.name, options), source=None if file is None else str(file))


def load_problem(path: str | Path, *, segmenter: Segmenter | None = None) -> TransferProblem:
    """Read and validate a problem YAML file: the steps :func:`tbbf_planner.stages.prepare_problem` runs
    (segment, bind, build), without their artefacts.

    Args:
        path: the problem file.
        segmenter: ``segmenter(demo, checkpoint or None) -> segments`` for a ``segments: predict`` file
            (:func:`tbbf_planner.load_problem` passes the shipped one); without it such a file is an error.

    Raises:
        ValidationError: naming the file, the field and what was expected.
    """
    spec = read_problem_spec(path)
    demo_spec, demo = problem_demo(spec)
    segs = problem_segments(spec, demo, segmenter)
    return build_problem(spec, demo_spec, demo, bind_problem_segments(spec, demo, segs).segments)


def make_problem(demo: Demonstration, new_poses: Mapping[str, Any] | Scene, *,
                 segments: Sequence[Segment] | str | Mapping[str, Any] | None = None,
                 bindings: Mapping[int, str | None] | None = None, limits: Limits | None = None,
                 tolerances: Tolerances | None = None, knots: KnotConfig | None = None, backend: str = "casadi",
                 options: Mapping[str, Any] | None = None, demo_spec: DemoSpec | None = None,
                 segmenter: Segmenter | None = None) -> TransferProblem:
    """A problem from a demonstration in memory and the new object poses, validated as a problem file is.

    Args:
        demo: a :class:`tbbf_planner.demo.Demonstration` with labels (or give ``segments``) and a scene.
        new_poses: object -> ``[x, y, yaw]`` (m, rad) or ``(4, 4)`` pose, or a :class:`tbbf_planner.scene.Scene`.
        segments: list of :class:`Segment` (default: the demonstration's labels and bindings), or a
            ``segments`` field of a problem file (``"from_demo"``, ``"predict"``, ``{predict: CHECKPOINT}``);
            predicted segments are bound by :mod:`tbbf_planner.transfer.binding`'s rule.
        bindings: segment index -> object, overriding.
        segmenter: for ``"predict"``, as for :func:`load_problem`.
        demo_spec: where the demo came from, for :func:`save_problem` (default: its source file, if any).
    """
    from tbbf_planner._validate import check_type
    from tbbf_planner.demo import Demonstration

    check_type(demo, Demonstration, "demo", "a Demonstration")
    if segments is None or isinstance(segments, (str, Mapping)):
        sspec = segments_spec(segments, None, Path.cwd())
        if sspec.kind == "predict" and segmenter is not None:
            segs, origin = check_segments(segmenter(demo, sspec.model), demo), BindingSource.GIVEN
        else:
            segs, origin = given_segments(sspec, demo), BindingSource.LABELS
        predicted = sspec.kind == "predict"
    else:
        segs, origin, predicted = check_segments(segments, demo), BindingSource.GIVEN, False
    if bindings is not None and not isinstance(bindings, Mapping):
        raise ValidationError(f"got {bindings!r}", field="bindings", expected="a mapping segment index -> object")
    if any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) for k in (bindings or {})):
        raise ValidationError(f"got {bindings!r}", field="bindings", expected="segment indices (integers)")
    overrides = {int(k): v for k, v in (bindings or {}).items()}
    bound = bind_segments(segs, demo, origin=origin, use_rule=predicted, overrides=overrides,
                          overrides_source=BindingSource.GIVEN)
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
    return _assemble(demo, demo_spec, bound.segments, new_poses, limits=limits or Limits(),
                     tolerances=tolerances or Tolerances(), knots=knots or KnotConfig(),
                     backend=BackendConfig(backend, dict(options or {})), file=None)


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
    from tbbf_planner.io import atomic_write_bytes

    path = Path(path)
    text = yaml.safe_dump(problem_to_dict(problem, path.parent), sort_keys=False)
    return atomic_write_bytes(path, text.encode(), overwrite=overwrite)
