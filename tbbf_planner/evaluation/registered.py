"""A trial with registered poses (``tbbf evaluate --poses registered``): plan on what was perceived, judge
in the world.

:func:`register_trial` renders the new layout's RGB-D image from the TRUE scene (the demonstration's scene
with the trial's new poses) under the trial's own lighting (:meth:`~tbbf_planner.evaluation.harness.Trial.lighting`)
and sensor noise seeded by the trial, registers the demonstration against it
(:func:`~tbbf_planner.perception.api.register_demonstration`), writes ``registration.json`` and
``overlay.png`` into the trial's folder, and returns what the problem is built from: the demonstration
with its perceived scene record and the perceived new poses
(:func:`~tbbf_planner.perception.api.perceived_inputs`: the task objects as fitted in the demonstration
image, ``geometry="perceived"``, or their recorded shapes and demonstration poses, ``"recorded"``; every
other object of the image an obstacle; the row's ``reg_geometry`` says which), and
the true scene, in which the pipeline simulates and builds every success criterion
(``run_problem(..., sim_scene=true_scene)``). A registration that is ambiguous or incomplete raises a
named error after its evidence is in the row: the harness counts a failed trial of stage
``registration`` with that reason.

:func:`registration_evidence` compares the registration with the truth the generator knows, per task
object: the position error (mm, perceived centre against the true one), the yaw error (deg, the yaw the
planner is given against the true yaw, modulo the object's shape symmetry,
:func:`~tbbf_planner.transfer.symmetry.yaw_symmetry`; 0 for a cylinder) and whether the identity is right
(the true object nearest the perceived centre is the one named, and the centre lies within its footprint
radius). The row gains :data:`EVIDENCE_COLUMNS`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["register_trial", "registration_evidence", "true_scene_of", "EVIDENCE_COLUMNS"]

#: the columns a registered trial adds to its row
EVIDENCE_COLUMNS = ("reg_status", "reg_identity_ok", "reg_pos_err_mm_max", "reg_yaw_err_deg_max", "reg_objects",
                    "reg_obstacles", "reg_s", "reg_geometry", "reg_renderer")


def true_scene_of(demo, poses: dict[str, Any]):
    """The demonstration's scene with every object of ``poses`` (name -> [x, y, yaw]) moved there."""
    from tbbf_planner.scene import Scene

    scene = Scene.from_dict(demo.scene)
    for name, (x, y, yaw) in poses.items():
        if name in scene.object_names:
            scene = scene.with_object_pose(name, float(x), float(y), float(yaw))
    return scene


def _yaw_err_deg(a: float, b: float, period: float) -> float:
    if period <= 0.0:  # a shape of continuous symmetry (a cylinder): every yaw is the same object
        return 0.0
    d = (a - b + period / 2) % period - period / 2
    return abs(math.degrees(d))


def registration_evidence(reg, true_scene, demo, geometry: str = "recorded") -> dict[str, Any]:
    """Per task object and summed up: the registration against the truth (module docstring). ``geometry``:
    the yaw the planner is given (:func:`~tbbf_planner.perception.api.problem_poses`): ``"recorded"`` the
    record's demonstration yaw plus the perceived turn, ``"perceived"`` the perceived yaw.

    Returns ``{"objects": [...], "identity_ok", "pos_err_mm_max", "yaw_err_deg_max"}``; an object not
    found has NaN errors and a wrong identity."""
    from tbbf_planner.perception.planar import wrap_angle
    from tbbf_planner.transfer.symmetry import yaw_symmetry

    # the yaw the planner is given (perception.api.problem_poses), for an ambiguous object's first candidate too
    rec = ({x.get("spec", {}).get("name"): x.get("yaw") for x in (demo.scene or {}).get("objects", [])}
           if geometry == "recorded" else {})
    planned = {o.name: (o.new_pose.yaw if rec.get(o.name) is None or o.demo_pose is None
                        else float(rec[o.name]) + wrap_angle(o.new_pose.yaw - o.demo_pose.yaw))
               for o in reg.objects if o.new_pose is not None}
    rows = []
    for o in reg.objects:
        row = {"name": o.name, "status": o.status.value, "pos_err_mm": math.nan, "yaw_err_deg": math.nan,
               "identity_ok": False}
        if o.new_pose is not None and o.name in true_scene.object_names:
            t = true_scene.object(o.name)
            p = np.array([o.new_pose.x, o.new_pose.y])
            row["pos_err_mm"] = float(1000.0 * np.hypot(*(p - [t.x, t.y])))
            row["yaw_err_deg"] = _yaw_err_deg(planned.get(o.name, o.new_pose.yaw), t.yaw, yaw_symmetry(t.spec))
            dist = {x.name: float(np.hypot(*(p - [x.x, x.y]))) for x in true_scene.objects}
            nearest = min(dist, key=dist.get)
            row["identity_ok"] = nearest == o.name and dist[o.name] <= t.spec.footprint_radius
            row["nearest_true_object"] = nearest
        rows.append(row)
    pos = [r["pos_err_mm"] for r in rows]
    yaw = [r["yaw_err_deg"] for r in rows]
    return {"objects": rows, "identity_ok": bool(rows) and all(r["identity_ok"] for r in rows),
            "pos_err_mm_max": float(np.max(pos)) if rows else math.nan,
            "yaw_err_deg_max": float(np.max(yaw)) if rows else math.nan}


def register_trial(trial, demo, poses: dict[str, Any], folder: str | Path, row: dict[str, Any], segments=None,
                   geometry: str | None = None, renderer: str | None = None):
    """Render, register and compare one trial's new scene (module docstring): ``(demo, new_poses,
    true_scene, segments)`` for the problem builder and the pipeline. Fills the :data:`EVIDENCE_COLUMNS`
    of ``row`` (``reg_geometry``: where the task objects' shapes and demonstration poses came from).
    ``geometry``: :func:`~tbbf_planner.perception.api.perceived_inputs`'s (None: its default). Predicted
    ``segments`` (None: the labels) prompt the registration (their Grasp / Use / Release keyframes,
    :func:`~tbbf_planner.perception.api.prompted_by`), bound to objects by the binding rule on the
    demonstration's scene as the planner sees it, before they prompt: ``"perceived"``, the objects the
    demonstration IMAGE shows (:func:`~tbbf_planner.perception.demo_scene.bind_on_demo_image`; the record only
    names them), ``"recorded"``, its record. ``bindings.json`` (in ``folder``) keeps the decisions. ``renderer`` renders
    the new scene's image (None: :data:`~tbbf_planner.data.render_drake.DEFAULT_RENDERER`); a demonstration
    image from another renderer is rendered again by it
    (:func:`~tbbf_planner.perception.scene_image.rerender_demo_image`), so both images come from one renderer.

    Raises:
        ValidationError: the registration is ambiguous or incomplete (field ``registration``), or the
            images are unusable (the registration's own named errors).
    """
    from tbbf_planner.io import write_json
    from tbbf_planner.perception.api import (check_registration, perceived_inputs, prompted_by,
                                             register_demonstration, write_registration)
    from tbbf_planner.perception.geometry import DEFAULT_GEOMETRY, check_geometry
    from tbbf_planner.perception.scene_image import render_new_scene, rerender_demo_image

    from tbbf_planner.data.render_drake import DEFAULT_RENDERER

    geometry = check_geometry(DEFAULT_GEOMETRY if geometry is None else geometry)
    renderer = DEFAULT_RENDERER if renderer is None else renderer
    folder = Path(folder)
    true = true_scene_of(demo, poses)
    rng = np.random.default_rng(np.random.SeedSequence([int(trial.lighting_seed), 0x1AC3]))
    if demo.meta.get("image_renderer", "raycast") != renderer:  # the demonstration's image too, by the same renderer
        demo = rerender_demo_image(demo, np.random.default_rng(np.random.SeedSequence([int(trial.lighting_seed),
                                                                                      0xD1A])), renderer)
    image = render_new_scene(true, rng, lighting=trial.lighting(), renderer=renderer)
    prompting = demo
    if segments is not None:  # prompted by the predicted segments' keyframes, bound before they prompt
        (folder / "stage").write_text("segmentation")  # a binding refused is the segmentation's (the harness)
        if geometry == "perceived" and all(s.obj is None for s in segments):  # on the objects the image shows
            from tbbf_planner.perception.demo_scene import bind_on_demo_image

            bound = bind_on_demo_image(segments, demo)
        else:  # on the demonstration's record (and segments given bound: ``--bindings oracle``)
            from tbbf_planner.transfer.binding import BindingSource, bind_segments

            bound = bind_segments(segments, demo, origin=BindingSource.GIVEN, use_rule=True)
        write_json(folder / "bindings.json", bound.to_dict())
        segments = bound.segments
        (folder / "stage").write_text("registration")
        if demo.labels is not None:  # the bindings the planner gets against the truth (the record rule's before)
            from tbbf_planner.evaluation.harness import true_objects, wrong_bindings

            row.update(wrong_bindings(segments, true_objects(demo.segments, segments)))
        prompting = prompted_by(demo, segments)
    reg = register_demonstration(prompting, image)
    write_registration(reg, folder, None)
    ev = registration_evidence(reg, true, demo, geometry)
    write_json(folder / "registration_evidence.json", ev)
    row.update(reg_status=reg.status.value, reg_identity_ok=ev["identity_ok"],
               reg_pos_err_mm_max=ev["pos_err_mm_max"], reg_yaw_err_deg_max=ev["yaw_err_deg_max"],
               reg_obstacles=len(reg.obstacles), reg_s=float(reg.seconds), reg_geometry=geometry,
               reg_renderer=renderer,
               reg_objects=";".join(f"{o['name']}:{o['status']}:{o['pos_err_mm']:.1f}mm:{o['yaw_err_deg']:.1f}deg:"
                                    f"{'id' if o['identity_ok'] else 'WRONG'}" for o in ev["objects"]))
    check_registration(reg)
    demo_p, new_poses = perceived_inputs(reg, demo, geometry=geometry)
    return demo_p, new_poses, true, segments
