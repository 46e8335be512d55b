"""Registration of a demonstration's task objects in a new-scene image, from files to files.

:func:`register_demonstration` takes a :class:`~tbbf_planner.demo.Demonstration` (states, segments from its
labels, image, depth) and a :class:`~tbbf_planner.perception.scene_image.SceneImage`; it reads the
demonstration's camera (intrinsics and hand-eye calibration) from its scene record and nothing else of it
— no object poses. :func:`write_registration` writes ``registration.json``, ``overlay.png`` and
``problem.yaml`` (the demonstration file and the perceived new poses, ready for ``tbbf solve``;
:func:`problem_poses` says how a yaw known only up to the object's symmetry is written).

:func:`perceived_inputs` turns a registration into what the problem builder takes: the demonstration
with its scene record reduced to the task objects (the objects its Grasp / Use / Release segments act
on) plus every other object of the new image as an obstacle (a fitted box or cylinder from its footprint
and height, ``obstacle_<candidate>``), and the perceived new poses. The planner then sees the perceived
scene; the demonstration's other recorded objects (clutter where the demonstration was recorded) are not
in it. The task objects' shapes and demonstration poses are the ones perceived in the demonstration image
(``geometry="perceived"``, :mod:`~tbbf_planner.perception.geometry`) or the record's (``"recorded"``, the
default :data:`~tbbf_planner.perception.geometry.DEFAULT_GEOMETRY`).
:func:`check_registration` is the gate: an ambiguous or incomplete registration is a named error.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np

from tbbf_planner.camera import Camera
from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.planar import View
from tbbf_planner.perception.prompts import keyframe_prompts
from tbbf_planner.perception.register import RegisterConfig, register_views
from tbbf_planner.perception.result import Registration
from tbbf_planner.perception.scene_image import SceneImage
from tbbf_planner.perception.segment import MaskBackend

logger = logging.getLogger(__name__)

__all__ = ["demo_camera", "register_demonstration", "problem_poses", "write_registration", "check_registration", "prompted_by",
           "perceived_inputs", "obstacle_spec", "OBSTACLE_PREFIX"]

#: the name of an obstacle of the perceived scene is this and its candidate index in the new image
OBSTACLE_PREFIX = "obstacle_"
#: kg, the mass given to a perceived obstacle (it is never grasped; the planner only keeps clear of it)
OBSTACLE_MASS = 0.5
#: m, the thinnest obstacle modelled (a sheet whose top the depth barely separates from the table)
MIN_OBSTACLE_HEIGHT = 0.003


def demo_camera(demo) -> tuple[Camera, np.ndarray]:
    """The demonstration's calibrated camera and ``X_WB`` (from its scene record's ``camera`` / ``X_WB``)."""
    scene = demo.scene or {}
    if "camera" not in scene:
        raise ValidationError("the demonstration has no camera calibration", file=demo.source, field="scene.camera",
                              expected="the camera's intrinsics and hand-eye calibration X_BC")
    try:
        cam = Camera.from_dict(scene["camera"])
    except ValidationError as exc:
        raise ValidationError(exc.message, file=demo.source, field=f"scene.camera.{exc.field}",
                              expected=exc.expected) from None
    return cam, np.asarray(scene.get("X_WB", np.eye(4)), dtype=np.float64)


def register_demonstration(demo, new: SceneImage, *, backend: MaskBackend | None = None,
                           config: RegisterConfig | None = None, corrector="local") -> Registration:
    """Register ``demo``'s Grasp / Use / Release objects in ``new`` (:func:`register_views`).

    ``corrector``: LAP-VC, the correction of the keyframe prompts before they select objects
    (:mod:`~tbbf_planner.perception.correct`): ``"local"`` (default, the convex alignment), ``"llm"`` (a
    vision LLM behind an OpenAI-compatible endpoint, configured by ``TBBF_LLM_*`` environment variables:
    :mod:`~tbbf_planner.perception.llm_corrector`; none is reachable offline), a :class:`~tbbf_planner.perception.correct.Corrector`,
    or None (the prompts as projected). The Use keyframes' wrist forces go with the prompts, so a contact
    shows an object's height where the view has no depth, and so does the hand's orientation, so a Use or
    Release done holding a tool is prompted at the tool's ends
    (:func:`~tbbf_planner.perception.prompts.held_tool_prompts`).

    Raises:
        ValidationError: no image or depth, wrong size, blank, another camera, no table plane, no
            G / U / RL segment — naming the file and the field (``demo.depth``, ``new_image.rgb``, ...).
    """
    cam, X_WB = demo_camera(demo)
    if demo.image is None:
        raise ValidationError("the demonstration has no image", file=demo.source, field="image",
                              expected="the camera image of the scene before the task")
    if new.camera.to_dict() != cam.to_dict() and _camera_differs(new.camera, cam):
        raise ValidationError("the new image was taken by another camera than the demonstration's",
                              file=new.source, field="camera_json",
                              expected=f"the calibrated camera {cam.width_px}x{cam.height_px}, fx {cam.fx:g}")
    prompts = keyframe_prompts(demo.p_WE, demo.segments, cam, X_WB, wrench_E=demo.wrench_E, rvec_WE=demo.rvec_WE)
    from tbbf_planner.perception.self_filter import demo_robot_q, image_robot_q, self_filtered

    d_view = self_filtered(View(demo.image, demo.depth, cam, X_WB), demo_robot_q(demo))
    n_view = self_filtered(View(new.rgb, new.depth, new.camera, np.asarray(new.X_WB)), image_robot_q(new))
    if isinstance(corrector, str):
        from tbbf_planner.perception.correct import make_corrector

        corrector = make_corrector(corrector)
    return register_views(d_view, n_view, prompts, backend=backend, config=config, corrector=corrector,
                          files=(demo.source, new.source))


def _camera_differs(a: Camera, b: Camera) -> bool:
    """Intrinsics or pose differ by more than rounding (1e-6 px / 1e-6 m)."""
    return (a.width_px, a.height_px) != (b.width_px, b.height_px) or not np.allclose(
        [a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=1e-6) or not np.allclose(a.X_BC, b.X_BC, atol=1e-6)


def prompted_by(demo, segments):
    """``demo`` with its labels and segment objects replaced by ``segments`` (bound ones): the registration
    is then prompted by THOSE segments' keyframes and names the objects by their bindings — a predicted
    segmentation's errors reach the registration, as in the paper's pipeline."""
    import dataclasses

    from tbbf_planner.therbligs import segments_to_labels

    segs = list(segments)
    meta = {**demo.meta, "segments": [{"therblig": s.therblig.code, "object": s.obj} for s in segs]}
    return dataclasses.replace(demo, labels=segments_to_labels(segs, demo.n_frames), meta=meta)


def problem_poses(reg: Registration, demo=None, *, geometry: str = "recorded") -> dict[str, list[float]]:
    """The new poses to write in a problem file: object -> [x, y, yaw] (m, rad).

    x, y are the perceived ones. A perceived yaw is known only up to the object's symmetry (a half turn
    for a box). ``geometry="recorded"`` (a problem file that names the demonstration, whose scene record
    gives the objects' demonstration poses): the yaw written is the record's demonstration yaw plus the
    perceived turn (new perceived yaw - demonstration perceived yaw), which keeps the grasp turning with
    the object; without a record (``demo`` None or the object absent from it) the perceived yaw.
    ``geometry="perceived"`` (the demonstration poses are the perceived ones too,
    :mod:`~tbbf_planner.perception.geometry`): the perceived yaw."""
    from tbbf_planner.perception.geometry import new_task_poses

    return new_task_poses(reg, demo, geometry)


def write_registration(reg: Registration, out: str | Path, demo_path: str | Path | None,
                       demo=None, *, image_path: str | Path | None = None, corrector: str = "local") -> dict[str, Path]:
    """Write ``registration.json``, ``overlay.png`` and (with ``demo_path``) ``problem.yaml`` into ``out``.

    With ``image_path`` (the new-scene image registered) the problem names the image (``new_image: {file,
    corrector}``): ``tbbf solve`` registers it again, the same way (the registration is deterministic), and
    plans on the whole perceived scene — the task objects' perceived shapes and poses and every other
    object of the image an obstacle (:func:`perceived_inputs`) — and judges in the image's true scene where
    it carries one. Without it the problem gives the perceived poses of the task objects alone
    (``new_poses`` from :func:`problem_poses` with ``demo``; no obstacles: the header says so)."""
    import yaml

    from tbbf_planner.io import atomic_write_bytes
    from tbbf_planner.perception.overlay import save_overlay

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"registration": reg.save(out / "registration.json"), "overlay": save_overlay(reg, out / "overlay.png")}
    if demo_path is not None:
        rel = os.path.relpath(Path(demo_path).resolve(), out.resolve())
        doc: dict = {"demo": {"file": rel}, "segments": "from_demo"}
        head = f"# tbbf register ({reg.backend} backend, status {reg.status.value}); see registration.json.\n"
        if image_path is not None:
            doc["new_image"] = {"file": os.path.relpath(Path(image_path).resolve(), out.resolve()),
                                "corrector": corrector}
            head += ("# tbbf solve registers new_image again (deterministic) and plans on the perceived scene:\n"
                     f"# {len(reg.objects)} task objects, {len(reg.obstacles)} other objects as obstacles.\n")
        else:
            doc["new_poses"] = problem_poses(reg, demo)
            head += ("# the perceived new poses of the task objects only (no obstacles: give the image for\n"
                     "# the whole perceived scene); objects not listed keep their demonstration pose.\n")
        doc["backend"] = {"name": "casadi"}
        paths["problem"] = atomic_write_bytes(out / "problem.yaml", (head + yaml.safe_dump(
            doc, sort_keys=False, default_flow_style=None)).encode(), overwrite=True)
    return paths


def check_registration(reg: Registration, file: str | Path | None = None) -> Registration:
    """``reg`` if every task object was found once in both images.

    Raises:
        ValidationError: field ``registration``, naming each object that is ambiguous (with its
            candidates) or not found, and the registration's notes.
    """
    if reg.status.value == "ok":
        return reg
    bad = [f"{o.name} {o.status.value}" for o in reg.objects if o.status.value != "ok"] or ["no task object"]
    notes = "; ".join(reg.notes)
    raise ValidationError(f"registration {reg.status.value}: " + "; ".join(bad) + (f" [{notes}]" if notes else ""),
                          file=file, field="registration",
                          expected="every object the demonstration acts on found once in the new image")


def obstacle_spec(obstacle, name: str):
    """The :class:`~tbbf_planner.scene.ObjectSpec` of a perceived obstacle: a box of the fitted rectangle's
    sides or a cylinder of the fitted disc's radius, as tall as its perceived top face; an obstacle of
    several prisms (:attr:`~tbbf_planner.perception.result.Obstacle.parts`) is a composite of them, each
    from the table up, posed in the frame of its whole footprint (``x``, ``y``, ``yaw``), where the
    planner keeps clear of each part (:func:`~tbbf_planner.transfer.retarget.object_prisms`)."""
    from tbbf_planner.scene import ObjectSpec, Part

    fp = obstacle.footprint
    prisms = obstacle.prisms()
    if len(prisms) < 2:
        return _prism_spec(ObjectSpec, name, fp, obstacle.height)
    c, s = math.cos(float(fp["yaw"])), math.sin(float(fp["yaw"]))
    parts = []
    for pf, ph in prisms:
        dx, dy = float(pf["x"]) - float(fp["x"]), float(pf["y"]) - float(fp["y"])
        xyz = (c * dx + s * dy, -s * dx + c * dy, 0.0)
        h = max(float(ph), MIN_OBSTACLE_HEIGHT)
        if pf.get("kind") == "cylinder":
            parts.append(Part("cylinder", (float(pf["radius"]), h), xyz=xyz))
        else:
            parts.append(Part("box", (float(pf["length"]), float(pf["width"]), h), xyz=xyz,
                              rpy=(0.0, 0.0, float(pf["yaw"]) - float(fp["yaw"]))))
    return ObjectSpec(name, "composite", (), OBSTACLE_MASS, parts=tuple(parts), category="obstacle")


def _prism_spec(ObjectSpec, name: str, fp: dict, height: float):
    h = max(float(height), MIN_OBSTACLE_HEIGHT)
    if fp.get("kind") == "cylinder":
        return ObjectSpec(name, "cylinder", (float(fp["radius"]), h), OBSTACLE_MASS, category="obstacle")
    return ObjectSpec(name, "box", (float(fp["length"]), float(fp["width"]), h), OBSTACLE_MASS, category="obstacle")


def perceived_inputs(reg: Registration, demo, *, file: str | Path | None = None, geometry: str | None = None):
    """``(demonstration, new_poses)`` for the problem builder from a registration (module docstring).

    The demonstration is ``demo`` with its scene record's objects replaced by the task objects and the
    perceived obstacles (where the new image shows them; fits that overlap merged,
    :func:`~tbbf_planner.perception.obstacles.merge_overlapping`); ``new_poses`` is :func:`problem_poses`
    plus each obstacle's fitted pose. ``geometry`` (None: :data:`~tbbf_planner.perception.geometry.DEFAULT_GEOMETRY`):
    ``"perceived"``, each task object the box or cylinder fitted in the demonstration image at its
    perceived demonstration pose (mass and category from the record,
    :func:`~tbbf_planner.perception.geometry.perceived_task_objects`); ``"recorded"``, the record's
    geometry and demonstration poses. The demonstration's ``meta["perceived_scene"]["geometry"]`` says which.

    Raises:
        ValidationError: the registration is not ``ok`` (:func:`check_registration`), ``geometry`` is
            unknown, or (``"recorded"``) a task object is not in the demonstration's scene record.
    """
    import dataclasses

    from tbbf_planner.perception.geometry import DEFAULT_GEOMETRY, check_geometry, perceived_task_objects
    from tbbf_planner.scene import SceneObject

    geometry = check_geometry(DEFAULT_GEOMETRY if geometry is None else geometry)
    check_registration(reg, file)
    record = dict(demo.scene or {})
    names = {o.name for o in reg.objects}
    defaulted: list[str] = []
    if geometry == "perceived":
        kept, defaulted = perceived_task_objects(reg, demo)
    else:
        kept = [o for o in record.get("objects", []) if o.get("spec", {}).get("name") in names]
        missing = names - {o["spec"]["name"] for o in kept}
        if missing:
            raise ValidationError(f"registered objects {sorted(missing)} are not in the demonstration's scene record",
                                  file=demo.source, field="scene.objects",
                                  expected="the geometry of every object the demonstration acts on")
    from tbbf_planner.perception.obstacles import merge_overlapping
    from tbbf_planner.scene import LAYOUT_TOLERANCE

    poses = problem_poses(reg, demo, geometry=geometry)
    obstacles = merge_overlapping(reg.obstacles, LAYOUT_TOLERANCE)  # one object seen as several candidates
    for ob in obstacles:
        name = f"{OBSTACLE_PREFIX}{ob.candidate}"
        fp = ob.footprint
        kept.append(SceneObject(obstacle_spec(ob, name), float(fp["x"]), float(fp["y"]), float(fp["yaw"])).to_dict())
        poses[name] = [round(float(fp["x"]), 5), round(float(fp["y"]), 5), round(float(fp["yaw"]), 5)]
    record["objects"] = kept
    meta = {**demo.meta, "perceived_scene": {"obstacles": len(obstacles), "obstacles_seen": len(reg.obstacles),
                                             "backend": reg.backend, "geometry": geometry,
                                             "recordless": defaulted}}
    return dataclasses.replace(demo, scene=record, meta=meta), poses
