"""The front of the pipeline as separate steps: segment -> bind -> build, each with its artefact.

:func:`prepare_problem` turns a problem file (or its mapping) into a
:class:`~tbbf_planner.transfer.problem.TransferProblem`:

1. **segment** (:func:`segment_stage`): the file's ``segments`` — the demonstration's labels, the file's
   own list, or, only if it says ``predict``, the shipped MGSF segmenter's
   (:func:`tbbf_planner.segmentation.inference.segment`). Artefact ``segments.json``
   (:data:`SEGMENTS_FORMAT`): where the segments came from, the model and checkpoint, the status, the
   segments (therblig, start, stop) and the per-frame probabilities when a segmenter gave them.
2. **bind** (:func:`tbbf_planner.transfer.problem.bind_problem_segments`): each segment's object and how
   it was decided. Artefact ``bindings.json`` (:data:`tbbf_planner.transfer.binding.BINDINGS_FORMAT`).
3. **build** (:func:`tbbf_planner.transfer.problem.build_problem`): new poses, limits and the rest,
   validated.

A file that gives ``new_image:`` (a :class:`~tbbf_planner.perception.scene_image.SceneImage` ``.npz``, or
an RGB PNG with ``<stem>_depth.png``, relative to the file; or ``{file: PATH, corrector: local|llm|none}``,
the LAP-VC corrector of :func:`new_image_field`) instead of ``new_poses`` / ``new_scene`` is
**registered** first (:func:`register_stage`): the demonstration's task objects are found in the image
(:func:`tbbf_planner.perception.api.register_demonstration`; artefacts ``registration.json`` and
``overlay.png``), and the problem is built on the perceived scene
(:func:`tbbf_planner.perception.api.perceived_inputs`: the perceived poses, every other object of the
image an obstacle). Where the image file carries the scene it was rendered from (a generated one does),
that is the problem's ``true_scene``, the scene the simulation judges in. With ``segments: predict`` (and
no ``bindings``) the order is the paper's: segment, bind on the objects the demonstration IMAGE shows
(:func:`tbbf_planner.perception.demo_scene.bind_on_demo_image`), then register, prompted by those
segments' keyframes; otherwise the given segments prompt the registration and are bound on the perceived
task objects.

The segmenter lives here, not in :mod:`tbbf_planner.transfer`, which takes it as an argument
(:func:`mgsf_segmenter`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import write_json
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.transfer.problem import (ProblemSpec, TransferProblem, bind_problem_segments, build_problem,
                                           check_segments, problem_demo, problem_segments, read_problem_spec,
                                           segments_spec)

if TYPE_CHECKING:
    from tbbf_planner.demo import Demonstration

__all__ = ["SegmentsResult", "segment_stage", "mgsf_segmenter", "prepare_problem", "load_problem",
           "register_stage", "predict_segments", "SEGMENTS_FORMAT"]

log = logging.getLogger(__name__)

SEGMENTS_FORMAT = "tbbf.segments"
SEGMENTS_VERSION = 1


@dataclass(frozen=True)
class SegmentsResult:
    """The segmentation step's result.

    Attributes:
        segments: therblig segments over the demonstration's frames (objects as the source gave them).
        source: ``"from_demo"``, ``"list"`` (the problem file's) or ``"predict"``.
        status: ``"ok"`` or ``"failed"`` (with ``message``).
        model, checkpoint: the segmenter's model name and checkpoint file (None unless ``predict``).
        probabilities: ``(n, 7)`` per-frame therblig probabilities from the segmenter, or None.
        message: why the segmenter failed, when it did.
    """

    segments: tuple[Segment, ...]
    source: str
    status: str = "ok"
    model: str | None = None
    checkpoint: str | None = None
    probabilities: np.ndarray | None = None
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The ``segments.json`` artefact."""
        return {"format": SEGMENTS_FORMAT, "version": SEGMENTS_VERSION, "source": self.source,
                "status": self.status, "message": self.message, "model": self.model,
                "checkpoint": self.checkpoint, "therbligs": [t.code for t in Therblig],
                "segments": [{"therblig": s.therblig.code, "start": int(s.start), "stop": int(s.stop)}
                             for s in self.segments],
                "probabilities": None if self.probabilities is None else np.round(self.probabilities, 5).tolist()}


def _run_mgsf(demo: Demonstration, checkpoint: Path | None) -> SegmentsResult:
    """The shipped segmenter on ``demo`` (``checkpoint`` None: the default one); a failure is a result."""
    from tbbf_planner.segmentation.inference import SegmentationStatus, default_checkpoint, segment

    res = segment(demo, checkpoint)
    ckpt = str(checkpoint if checkpoint is not None else default_checkpoint())
    if res.status is not SegmentationStatus.OK:
        return SegmentsResult((), "predict", "failed", res.model or None, ckpt, message=res.message)
    log.info("segments predicted by %s: %d therbligs (%s)", res.model, len(res.segments),
             " ".join(sg.therblig.code for sg in res.segments))
    return SegmentsResult(tuple(res.segments), "predict", "ok", res.model, ckpt, res.probabilities)


def predict_segments(demo: Demonstration, checkpoint: Path | None = None) -> SegmentsResult:
    """The shipped MGSF's (or ``checkpoint``'s) segments of ``demo``, objects unset; a failure is a result
    (status ``"failed"``), so that its artefact can be saved."""
    return _run_mgsf(demo, checkpoint)


def _failed(result: SegmentsResult, file: str | Path | None) -> ValidationError:
    return ValidationError(f"the segmenter failed: {result.message}", file=file, field="segments",
                           expected="a demonstration the segmenter can read, or segments given as a list")


def mgsf_segmenter(demo: Demonstration, checkpoint: Path | None = None) -> tuple[Segment, ...]:
    """The shipped MGSF segmenter as a :data:`tbbf_planner.transfer.problem.Segmenter`: ``demo``'s
    therbligs (its labels unused), objects unset.

    Raises:
        ValidationError: the segmenter failed (field ``segments``).
    """
    res = _run_mgsf(demo, checkpoint)
    if res.status != "ok":
        raise _failed(res, None)
    return res.segments


def segment_stage(spec: ProblemSpec, demo: Demonstration) -> SegmentsResult:
    """The segmentation step: the segmenter runs only if the spec's ``segments`` says ``predict``.

    A failed segmentation is returned (status ``"failed"``), not raised, so that its artefact can be saved.
    """
    sspec = segments_spec(spec.raw.get("segments"), spec.file, spec.base)
    if sspec.kind == "predict":
        res = _run_mgsf(demo, sspec.model)
        if res.status == "ok":
            check_segments(res.segments, demo, spec.file)
        return res
    return SegmentsResult(problem_segments(spec, demo), sspec.kind)


def prepare_problem(source: str | Path | Mapping[str, Any], out_dir: str | Path | None = None) -> TransferProblem:
    """Segment, bind and build the problem of ``source`` (a problem YAML file, or its mapping with paths
    relative to the working directory), writing ``segments.json`` and ``bindings.json`` to ``out_dir``
    when given (each as soon as its step has run).

    Raises:
        ValidationError: naming the file, the field and what was expected (a failed segmentation: field
            ``segments``, after its artefact is written).
    """
    out = None if out_dir is None else Path(out_dir)
    spec = read_problem_spec(source)
    demo_spec, demo = problem_demo(spec)
    true_scene, perceived = None, "new_image" in spec.raw
    # predicted segments without the file's bindings: bound on the demonstration image's objects, they prompt
    predicted_first = (perceived and not spec.raw.get("bindings")
                       and segments_spec(spec.raw.get("segments"), spec.file, spec.base).kind == "predict")
    if perceived and not predicted_first:  # the given segments (or the file's bindings) prompt the registration
        spec, demo, true_scene = register_stage(spec, demo, out)
    seg = segment_stage(spec, demo)
    if out is not None:
        write_json(out / "segments.json", seg.to_dict())
    if seg.status != "ok":
        raise _failed(seg, spec.file)
    if predicted_first:  # bound on the demonstration image's objects, then they prompt the registration
        bindings = _bind_on_image(spec, demo, seg.segments)
        if out is not None:
            write_json(out / "bindings.json", bindings.to_dict())
        from tbbf_planner.perception.api import prompted_by

        spec, demo, true_scene = register_stage(spec, prompted_by(_demo_with_image(spec, demo), bindings.segments),
                                                out)
    else:
        bindings = bind_problem_segments(spec, demo, seg.segments, scene=_task_scene(demo) if perceived else None)
        if out is not None:
            write_json(out / "bindings.json", bindings.to_dict())
    problem = build_problem(spec, demo_spec, demo, bindings.segments)
    if perceived:
        problem = replace(problem, perceived=True, true_scene=true_scene)
    return problem


def _bind_on_image(spec: ProblemSpec, demo: Demonstration, segments):
    """Predicted ``segments`` bound on the objects the demonstration image shows
    (:func:`~tbbf_planner.perception.demo_scene.bind_on_demo_image`)."""
    from tbbf_planner.perception.demo_scene import bind_on_demo_image

    return bind_on_demo_image(segments, _demo_with_image(spec, demo), file=spec.file)


def register_stage(spec: ProblemSpec, demo: Demonstration, out_dir: Path | None = None):
    """The registration step of a ``new_image`` problem (module docstring): ``(spec, demo, true_scene)``
    — the spec with the perceived ``new_poses`` in place of ``new_image``, the demonstration with its
    perceived scene record, and the image's true scene (None where it carries none). Writes
    ``registration.json`` and ``overlay.png`` to ``out_dir`` (also when the registration fails).

    Raises:
        ValidationError: ``new_image`` beside ``new_poses`` / ``new_scene``, not a path, a missing or
            unreadable file, another camera than the demonstration's (field ``new_image ...``), or a
            registration that is ambiguous or incomplete (field ``registration``).
    """
    from tbbf_planner.perception.api import (check_registration, demo_camera, perceived_inputs,
                                             register_demonstration, write_registration)
    from tbbf_planner.perception.scene_image import SceneImage
    from tbbf_planner.scene import Scene

    raw, file = spec.raw, spec.file
    given = [k for k in ("new_poses", "new_scene") if k in raw]
    if given:
        raise ValidationError(f"new_image given with {given[0]}", file=file, field="new_image",
                              expected="exactly one of new_poses / new_scene / new_image")
    image_file, corrector = new_image_field(raw["new_image"], file)
    path = spec.base / image_file
    demo = _demo_with_image(spec, demo)
    try:
        cam, _ = demo_camera(demo)
        image = SceneImage.load(path, camera=cam)
        reg = register_demonstration(demo, image, corrector=None if corrector == "none" else corrector)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file, field=f"new_image ({exc.file or path}: {exc.field or '-'})",
                              expected=exc.expected) from None
    if out_dir is not None:
        write_registration(reg, out_dir, None)
    check_registration(reg, file)
    demo, poses = perceived_inputs(reg, demo, file=file)
    raw = {k: v for k, v in raw.items() if k != "new_image"}
    raw["new_poses"] = poses
    true = None if image.true_scene is None else Scene.from_dict(image.true_scene, file=path)
    log.info("registered %d objects and %d obstacles in %s", len(reg.objects), len(reg.obstacles), path)
    return ProblemSpec(raw, file, spec.base), demo, true


#: the correctors a problem's ``new_image.corrector`` may name (LAP-VC, :mod:`tbbf_planner.perception.correct`)
CORRECTORS = ("local", "llm", "none")


def new_image_field(value, file: str | None = None) -> tuple[str, str]:
    """``(image path, corrector)`` of a problem's ``new_image``: a path, or a mapping ``{file: PATH,
    corrector: local|llm|none}`` (default corrector ``local``).

    Raises:
        ValidationError: neither a path nor such a mapping, an unknown key or corrector (field
            ``new_image...``).
    """
    if isinstance(value, str):
        return value, "local"
    if not isinstance(value, Mapping) or not isinstance(value.get("file"), str):
        raise ValidationError(f"got {value!r}", file=file, field="new_image",
                              expected="the path of a new-scene image (.npz, or .png with _depth.png), or "
                                       "{file: PATH, corrector: local|llm|none}")
    for k in value:
        if k not in ("file", "corrector"):
            raise ValidationError(f"unknown key {k!r}", file=file, field=f"new_image.{k}",
                                  expected="file, corrector")
    corrector = value.get("corrector", "local")
    if corrector not in CORRECTORS:
        raise ValidationError(f"got {corrector!r}", file=file, field="new_image.corrector",
                              expected="one of " + ", ".join(CORRECTORS))
    return value["file"], corrector


def load_problem(path: str | Path) -> TransferProblem:
    """Read and validate a problem YAML file of any ``segments`` kind (``predict`` runs the shipped
    segmenter): :func:`prepare_problem` without artefacts."""
    return prepare_problem(path)


def _demo_with_image(spec: ProblemSpec, demo: Demonstration) -> Demonstration:
    """``demo``, or for a generated one without its image (problem files generate none) the same
    demonstration generated again with its RGB-D image, which the registration needs."""
    d = spec.raw.get("demo")
    if demo.image is not None or not isinstance(d, Mapping) or "generate" not in d:
        return demo
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.transfer.problem_checks import check_generate

    g = check_generate(d["generate"], spec.file)
    full = generate_demonstration(g["task"], g["scenario"], g["seed"], index=g["index"],
                                  config=GeneratorConfig(duration=g["duration"], render_image=True))
    if not np.array_equal(full.states, demo.states):
        raise ValidationError("the demonstration generated with its image differs from the one without",
                              file=spec.file, field="demo.generate", expected="a deterministic generator")
    return full


def _task_scene(demo: Demonstration):
    """The perceived scene record without its obstacles: the objects a segment may be bound to (an obstacle
    lies where the NEW image shows it, and may lie under a demonstrated keyframe)."""
    from tbbf_planner.perception.api import OBSTACLE_PREFIX

    scene = demo.scene_obj()
    return replace(scene, objects=tuple(o for o in scene.objects if not o.name.startswith(OBSTACLE_PREFIX)))
