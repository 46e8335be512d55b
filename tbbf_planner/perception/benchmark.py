"""Perception benchmark: register the task objects of the five novel tasks in fresh new scenes.

``python -m tbbf_planner.perception.benchmark --scenes N [--demos K] [--seed S] [--faults F,...] [--out DIR]
[--masks classical|yolo] [--renderer drake|raycast]``

``--masks`` picks the mask backend (:mod:`~tbbf_planner.perception.backends`; the same for every method).
``--renderer`` renders both images (the demonstrations' and the new scenes'): ``drake`` (the default,
:data:`~tbbf_planner.data.render_drake.DEFAULT_RENDERER`: Drake's ``RenderEngineVtk`` with the arm in
view, at the demonstration's first state and at home in the new scene, left out by the robot
self-filter, :mod:`~tbbf_planner.perception.self_filter`) or ``raycast`` (the project's ray caster, no
arm: the second renderer, which the perception was not tuned on).

Per task and scenario (``sim``: task objects only; ``com``: with the demonstration's clutter), ``K``
demonstrations are generated (seeds ``S + j``), and ``N`` new layouts are drawn (seeded from ``S``, the task,
the scenario, the fault and the scene's number: seeds no other part of the project uses) and rendered as
new-scene images (changed lighting, sensor noise, depth-sensor model: :func:`render_new_scene`); scene ``i``
is registered against demonstration ``i mod K``. Faults (:mod:`~tbbf_planner.perception.faults`):
``none``; ``calib`` (both images from a camera whose hand-eye pose is off by up to 5 mm and 1 degree while
perception is given the calibrated one); ``calib_large`` (1-3 cm, 1-3 degrees); ``grasp`` (every Grasp
keyframe 1-3 cm off its object's axis). The scenario is named ``sim+calib`` and so on.

Every scene is registered three ways (:data:`METHODS`): ``plain`` (the prompts as given), ``lapvc`` (the
prompts corrected by :class:`~tbbf_planner.perception.correct.LocalCorrector`) and ``lapvc_undo`` (and the
shared shift it found undone in the poses, where two objects support it: ``RegisterConfig.undo_shift``).
With ``--rgb-only`` every scene is instead registered from its RGB-D images (``depth``) and from the same
images without depth (``rgb_only``: :mod:`~tbbf_planner.perception.rgb_only`).

Per object of a Grasp / Use / Release segment:

* right object: the registration's position lies within 3 cm of the named object's true position and
  nearer to it than to any other object of the scene; an ambiguous match counts as a miss and is
  counted on its own (``ambiguous``), as is an object not found (``not found``);
* right object (displacement): the perceived displacement (new minus demonstration pose) lies within 3 cm
  of the named object's true displacement and nearer to it than to any other object's: the identity, free
  of a shift both images share (a calibration error); ``disp_err`` its error;
* on right objects: position error (m, x-y), and for boxes the yaw error modulo the box's half-turn
  symmetry (cylinders have none to measure);
* time per scene: the wall time of the registration (both segmentations, matching, poses; with LAP-VC
  the correction, the segmentations shared with ``plain``), s, and its CPU time (all threads of the
  process; on a shared machine the wall time also counts other jobs).

Alignment score per task (:func:`~tbbf_planner.perception.correct.alignment_score` on the named object's
TRUE top-face mask in the demonstration image, mean over the Grasp and Use prompts): the points as given,
corrected by LAP-VC, and moved by the feature-snapping baselines
(:func:`~tbbf_planner.perception.faults.snap_point`: SIFT, ORB, AKAZE, BRISK, FAST, GFTT keypoints, and
``knn`` over all of them; a detector the installed OpenCV lacks scores NaN).

Writes ``perception_benchmark.md`` (the tables, the machine named), ``perception_benchmark.csv`` (the
summary), ``perception_objects.csv`` (one row per object, scene and method) and ``perception_alignment.csv``;
each CSV ends with a ``# machine:`` line.
The ground truth is read only here, to inject faults and to score; the registration gets images, depth,
camera and prompts.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np

__all__ = ["run_benchmark", "score_registration", "main"]

logger = logging.getLogger(__name__)

#: m: a registered position this close to the named object (and nearest to it) is the right object.
RIGHT_RADIUS = 0.03
_SCEN_ID = {"sim": 1, "com": 2}


def _yaw_err(a: float, b: float) -> float:
    """|a - b| modulo a half turn, rad."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def _hidden_behind(reg, o, true_scene) -> str:
    """For an object not found: the true objects nearest the candidates of the first place that could hide
    it (``match["hidden_behind"]``, :func:`~tbbf_planner.perception.occlusion.hiding_places`) and the
    pixels at its height along their edge, e.g. ``"water_bottle (96 px)"``; "" otherwise."""
    places = o.match.get("hidden_behind") or []
    segs = getattr(reg, "segmentations", None)
    if not places or not segs or segs[1] is None:
        return ""
    names = []
    for i in places[0]["candidates"]:
        fp = segs[1].candidates[i].footprint
        near = min(true_scene.objects, key=lambda t: math.hypot(t.x - fp.x, t.y - fp.y))
        if near.name not in names:
            names.append(near.name)
    return f"{'+'.join(names)} ({places[0]['pieces_px']} px)"


def score_registration(reg, true_scene, true_demo=None) -> list[dict]:
    """One row per registered object: right / ambiguous / not found, position and yaw errors; with
    ``true_demo`` (the demonstration's true scene) also the displacement scores (module docstring)."""
    rows = []
    for o in reg.objects:
        row = {"object": o.name, "status": o.status.value, "method": o.method, "right": False,
               "pos_err": math.nan, "yaw_err": math.nan, "yaw_sift_err": math.nan, "yaw_footprint_err": math.nan,
               "right_disp": False, "disp_err": math.nan, "shape": o.shape, "inliers": o.match.get("inliers", 0),
               "hidden_behind": _hidden_behind(reg, o, true_scene)}
        if o.new_pose is not None and o.status.value == "ok" and o.name in true_scene.object_names:
            d = {t.name: math.hypot(t.x - o.new_pose.x, t.y - o.new_pose.y) for t in true_scene.objects}
            nearest = min(d, key=d.get)
            row["right"] = nearest == o.name and d[o.name] <= RIGHT_RADIUS
            if row["right"]:
                t = true_scene.object(o.name)
                row["pos_err"] = d[o.name]
                if o.shape == "box" and t.spec.shape == "box":
                    row["yaw_err"] = _yaw_err(o.new_pose.yaw, t.yaw)
                    for key in ("yaw_sift", "yaw_footprint"):  # the two estimates behind the yaw
                        if key in o.match:
                            row[f"{key}_err"] = _yaw_err(o.match[key], t.yaw)
            if true_demo is not None and o.demo_pose is not None and o.name in true_demo.object_names:
                t0 = true_demo.object(o.name)
                dx, dy = o.new_pose.x - o.demo_pose.x, o.new_pose.y - o.demo_pose.y
                disp = {t.name: math.hypot(t.x - t0.x - dx, t.y - t0.y - dy) for t in true_scene.objects}
                row["disp_err"] = disp[o.name]
                row["right_disp"] = min(disp, key=disp.get) == o.name and disp[o.name] <= RIGHT_RADIUS
        rows.append(row)
    return rows


class _CachedBackend:
    """A mask backend (``masks``: a name of :data:`~tbbf_planner.perception.backends.BACKENDS`), each view
    segmented once (the registrations of one scene share them)."""

    def __init__(self, masks: str = "classical"):
        from tbbf_planner.perception.backends import make_backend

        self.inner, self.name, self._cache = make_backend(masks), masks, {}

    def segment(self, view):
        key = id(view)
        if key not in self._cache or self._cache[key][0] is not view:
            self._cache = {k: v for k, v in self._cache.items() if k == key or len(self._cache) < 4}
            self._cache[key] = (view, self.inner.segment(view))
        return self._cache[key][1]


def _faulty_views(demo, new, fault: str, rng: np.random.Generator, renderer: str | None = None):
    """(demo, new-scene image, demo shot) with both images re-rendered by the same camera whose hand-eye
    pose is off as ``fault`` says (:func:`~tbbf_planner.perception.faults.miscalibrated_camera`); each
    keeps the calibrated camera (and the arm's joint angles its image records)."""
    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render_drake import render_with
    from tbbf_planner.perception.faults import miscalibrated_camera
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.perception.self_filter import demo_robot_q

    demo_scene = demo.scene_obj()
    true_cam = miscalibrated_camera(demo_scene.camera, fault, rng)
    shot = render_with(renderer, dataclasses.replace(demo_scene, camera=true_cam), rng=rng,  # the demo's lighting
                       robot_q=demo_robot_q(demo))
    demo = dataclasses.replace(demo, image=shot.rgb, depth=simulate_depth_sensor(shot.depth, rng))
    img = render_new_scene(dataclasses.replace(new, camera=true_cam), rng, renderer=renderer)
    return demo, dataclasses.replace(img, camera=new.camera), shot


def _demos(task: str, scenario: str, n_demos: int, seed: int, max_skips: int = 20, renderer: str | None = None) -> list:
    """``n_demos`` demonstrations of ``task`` from the seeds ``seed, seed + 1, ...`` (images by ``renderer``):
    a seed whose demonstration the generator cannot perform (no feasible layout) is logged and skipped for
    the next.

    Raises:
        GenerationError: more than ``max_skips`` seeds in a row could not be performed."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.data.performer import GenerationError

    demos, j, skipped = [], 0, 0
    kw = {} if renderer is None else {"config": GeneratorConfig(renderer=renderer)}
    while len(demos) < n_demos:
        try:
            demos.append(generate_demonstration(task, scenario, seed + j, index=0, **kw))
            skipped = 0
        except GenerationError as exc:
            skipped += 1
            logger.warning("%s %s: no demonstration from seed %d, skipped (%s)", task, scenario, seed + j, exc)
            if skipped > max_skips:
                raise
        j += 1
    return demos


def _scenes(task: str, scenario: str, n: int, n_demos: int, seed: int, fault: str = "none",
            renderer: str | None = None):
    """(demo, true new scene, new-scene image, demo shot, rng) for scene 0..n-1 of a task and scenario under
    ``fault`` (:data:`~tbbf_planner.perception.faults.FAULTS`); the demo shot (masks of the demonstration
    image) is rendered only for the calibration faults (else None)."""
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import TASKS, get_task, task_objects
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.scene import Scene

    spec = get_task(task)
    demos = _demos(task, scenario, n_demos, seed, renderer=renderer)
    task_id = list(TASKS).index(task)
    fault_id = ("none", "calib", "calib_large", "grasp").index(fault)
    for i in range(n):
        demo = demos[i % n_demos]
        scene = Scene.from_dict(demo.scene)
        clutter = [o.spec for o in scene.objects if o.name not in spec.object_names]
        # the fault-free and the calibration-fault scenes keep the seeds they always had
        key = [int(seed), 3571, task_id, _SCEN_ID[scenario], i] + ([fault_id] if fault_id > 1 else [])
        rng = np.random.default_rng(np.random.SeedSequence(key))
        kw = {"distractors": clutter} if scenario == "com" and clutter else {}
        new = sample_layout(task_objects(spec), scenario, rng, **kw)
        if fault in ("calib", "calib_large"):
            demo_f, img, shot = _faulty_views(demo, new, fault, rng, renderer)
            yield demo_f, new, img, shot, rng
        else:
            yield demo, new, render_new_scene(new, rng, renderer=renderer), None, rng


def _summary(task: str, scenario: str, rows: list[dict], times: list[float], method: str = "plain") -> dict:
    n = len(rows)
    pos = np.array([r["pos_err"] for r in rows if r["right"]])
    yaw = np.array([r["yaw_err"] for r in rows if r["right"] and not math.isnan(r["yaw_err"])])

    def q(a, p, scale):
        return float(np.percentile(a, p) * scale) if len(a) else math.nan

    disp = np.array([r["disp_err"] for r in rows if r.get("right_disp")])
    return {"task": task, "scenario": scenario, "method": method, "objects": n,
            "right_rate": sum(r["right"] for r in rows) / max(n, 1),
            "right_disp_rate": sum(r.get("right_disp", False) for r in rows) / max(n, 1),
            "disp_median_mm": q(disp, 50, 1e3), "disp_p95_mm": q(disp, 95, 1e3),
            "ambiguous": sum(r["status"] == "ambiguous" for r in rows),
            "not_found": sum(r["status"] in ("not_found", "not_in_demo") for r in rows),
            "pos_median_mm": q(pos, 50, 1e3), "pos_p95_mm": q(pos, 95, 1e3),
            "yaw_median_deg": q(yaw, 50, 180 / math.pi), "yaw_p95_deg": q(yaw, 95, 180 / math.pi),
            "time_median_s": float(np.median([w for w, _ in times])) if times else math.nan,
            "time_max_s": float(np.max([w for w, _ in times])) if times else math.nan,
            "cpu_median_s": float(np.median([c for _, c in times])) if times else math.nan, "scenes": len(times)}


#: the registrations compared per scene: without LAP-VC, with it, and with it undoing the shared shift
METHODS = ("plain", "lapvc", "lapvc_undo")
#: the registrations compared per scene with ``rgb_only``: RGB-D, and the same images without depth
RGB_METHODS = ("depth", "rgb_only")
#: the points of the alignment score: the prompt as given, LAP-VC's, and the feature-snapping baselines
ALIGN_METHODS = ("given", "lapvc", "sift", "orb", "akaze", "brisk", "fast", "gftt", "knn")


def _alignment(demo_view, shot, prompts, correction: dict, true_demo, kps: dict) -> list[dict]:
    """Alignment scores (:func:`~tbbf_planner.perception.correct.alignment_score`, on the TRUE top-face
    mask of the named object in the demonstration image) of each Grasp / Use prompt's point: as given,
    corrected by LAP-VC, and snapped by each feature baseline (:func:`~tbbf_planner.perception.faults.snap_point`).
    Each point is taken on the plane of the object's true top face; pixels through the calibrated camera."""
    from tbbf_planner.camera import project_points
    from tbbf_planner.perception.correct import alignment_score
    from tbbf_planner.perception.faults import snap_point
    from tbbf_planner.perception.planar import TablePlane, ray_points

    plane = TablePlane.horizontal(0.0)
    X_CW = np.linalg.inv(demo_view.X_WC)
    rows = []
    for p, rec in zip(prompts, correction["points"]):
        if p.therblig.code not in ("G", "U") or p.obj not in true_demo.object_names:
            continue
        h, top = true_demo.object(p.obj).spec.height, shot.top_masks[p.obj]
        q = np.array(p.p_WE[:2])
        row = {"object": p.obj, "therblig": p.therblig.code,
               "given": alignment_score(demo_view, plane, q, h, top),
               "lapvc": alignment_score(demo_view, plane, q + np.asarray(rec["correction_mm"]) / 1e3, h, top)}
        uv0 = project_points(demo_view.camera.K, X_CW, np.array([q[0], q[1], h]))
        for det in ALIGN_METHODS[2:]:
            if kps[det] is None:  # not in this OpenCV
                row[det] = math.nan
                continue
            uv = snap_point(uv0, kps[det])
            xy = ray_points(demo_view, plane, uv[None], h)[0, :2]
            row[det] = alignment_score(demo_view, plane, xy, h, top) if np.isfinite(xy).all() else 0.0
        rows.append(row)
    return rows


def _register_rgb(demo, image, prompts, backend):
    """{method: (Registration, (wall s, CPU s))} of one scene with depth and without (:data:`RGB_METHODS`)."""
    from tbbf_planner.perception.api import demo_camera
    from tbbf_planner.perception.planar import View
    from tbbf_planner.perception.register import register_views

    from tbbf_planner.perception.self_filter import demo_robot_q, image_robot_q, self_filtered

    cam, X_WB = demo_camera(demo)
    out = {}
    for method in RGB_METHODS:
        depth = method == "depth"
        dv = self_filtered(View(demo.image, demo.depth if depth else None, cam, X_WB), demo_robot_q(demo))
        nv = self_filtered(View(image.rgb, image.depth if depth else None, image.camera, np.asarray(image.X_WB)),
                           image_robot_q(image))
        t0, c0 = time.perf_counter(), time.process_time()
        out[method] = (register_views(dv, nv, prompts, backend=backend if depth else None),
                       (time.perf_counter() - t0, time.process_time() - c0))
    return out, View(demo.image, demo.depth, cam, X_WB)


def _register_scene(demo, image, prompts, backend):
    """{method: (Registration, (wall s, CPU s))} of one scene (:data:`METHODS`)."""
    import copy

    from tbbf_planner.perception.api import demo_camera
    from tbbf_planner.perception.correct import LocalCorrector
    from tbbf_planner.perception.planar import View
    from tbbf_planner.perception.register import _undo_shift, register_views
    from tbbf_planner.perception.self_filter import demo_robot_q, image_robot_q, self_filtered

    cam, X_WB = demo_camera(demo)
    t0, c0 = time.perf_counter(), time.process_time()  # the self-filter is part of the registration's time
    dv = self_filtered(View(demo.image, demo.depth, cam, X_WB), demo_robot_q(demo))
    nv = self_filtered(View(image.rgb, image.depth, image.camera, np.asarray(image.X_WB)), image_robot_q(image))
    filt = (time.perf_counter() - t0, time.process_time() - c0)
    out = {}
    for method in METHODS[:2]:
        t0, c0 = time.perf_counter(), time.process_time()
        out[method] = (register_views(dv, nv, prompts, backend=backend,
                                      corrector=LocalCorrector() if method == "lapvc" else None),
                       (time.perf_counter() - t0 + filt[0], time.process_time() - c0 + filt[1]))
    reg, times = out["lapvc"]
    undone = copy.copy(reg)
    undone.objects, undone.obstacles = copy.deepcopy(reg.objects), list(reg.obstacles)
    if reg.correction["status"] == "ok" and reg.correction["shift_support"] >= 2:
        from tbbf_planner.perception.correct import Correction

        c = reg.correction
        _undo_shift(undone.objects, undone.obstacles,
                    Correction([], c["points"], tuple(c["shift_mm"]), c["turn_deg"], tuple(c["center_mm"])))
    out["lapvc_undo"] = (undone, times)
    return out, dv


def run_benchmark(n_scenes: int, *, n_demos: int = 2, seed: int = 910_000, tasks=None,
                  scenarios=("sim", "com"), faults=("none",),
                  rgb_only: bool = False, masks: str = "classical",
                  renderer: str | None = None) -> tuple[list[dict], list[dict], list[dict]]:
    """(summary rows per task, scenario + fault and method; per-object rows; alignment rows per task and
    scenario + fault) of the benchmark (module docstring); ``rgb_only`` compares :data:`RGB_METHODS`
    instead of :data:`METHODS` (and scores no alignment); ``renderer`` renders both images (None: the
    default renderer).

    Long: one loop over scenarios, faults, tasks and scenes, each scene registered by every method."""
    from tbbf_planner.data.render_drake import render_with
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.perception.api import demo_camera
    from tbbf_planner.perception.faults import keypoints, offset_grasps
    from tbbf_planner.perception.prompts import keyframe_prompts
    from tbbf_planner.perception.self_filter import demo_robot_q
    from tbbf_planner.scene import Scene

    if isinstance(faults, bool):  # the former flag: the calibration fault alone
        faults = ("calib",) if faults else ("none",)
    summaries, all_rows, align = [], [], []
    for scenario in scenarios:
        for fault in faults:
            name = scenario if fault == "none" else f"{scenario}+{fault}"
            for task in tasks or NOVEL_TASKS:
                methods = RGB_METHODS if rgb_only else METHODS
                rows = {m: [] for m in methods}
                times = {m: [] for m in methods}
                al, shots, kp_cache = [], {}, {}
                for i, (demo, new, image, shot, rng) in enumerate(_scenes(task, scenario, n_scenes, n_demos, seed,
                                                                          fault, renderer)):
                    true_demo = Scene.from_dict(demo.scene)
                    if shot is None:  # the stored demonstration image: its masks from a render of its scene
                        if id(demo.image) not in shots:
                            shots[id(demo.image)] = render_with(renderer, true_demo, rng=np.random.default_rng(0),
                                                                robot_q=demo_robot_q(demo))
                        shot = shots[id(demo.image)]
                    cam, X_WB = demo_camera(demo)
                    prompts = keyframe_prompts(demo.p_WE, demo.segments, cam, X_WB, demo.wrench_E, demo.rvec_WE)
                    if fault == "grasp":
                        prompts = offset_grasps(prompts, true_demo, rng)
                    regs, dv = (_register_rgb if rgb_only else _register_scene)(demo, image, prompts,
                                                                              _CachedBackend(masks))
                    for m, (reg, t) in regs.items():
                        times[m].append(t)
                        for r in score_registration(reg, new, true_demo):
                            rows[m].append({"task": task, "scenario": name, "scene": i, **r,
                                            "identity": r["method"], "method": m})
                    if rgb_only:
                        continue
                    kps = kp_cache.setdefault(id(demo.image), keypoints(demo.image))
                    if len(kp_cache) > 4:
                        kp_cache.clear()
                    al += _alignment(dv, shot, prompts, regs["lapvc"][0].correction, true_demo, kps)
                for m in methods:
                    summaries.append(_summary(task, name, rows[m], times[m], m))
                    all_rows += rows[m]
                align.append({"task": task, "scenario": name, "points": len(al),
                              **{k: float(np.mean([a[k] for a in al])) if al else math.nan for k in ALIGN_METHODS}})
                logger.info("%s %s: %s | %s", task, name, summaries[-len(methods):], align[-1])
    return summaries, all_rows, align


def _markdown(summaries: list[dict], align: list[dict], machine: str, args) -> str:
    head = ("| task | scenario | method | objects | right | right (displacement) | ambiguous | not found | "
            "pos median mm | pos p95 mm | disp. median mm | disp. p95 mm | "
            "yaw median deg | yaw p95 deg | wall median s | wall max s | CPU median s |\n|" + "---|" * 17 + "\n")
    body = "".join(
        f"| {s['task']} | {s['scenario']} | {s['method']} | {s['objects']} | {100 * s['right_rate']:.1f} % | "
        f"{100 * s['right_disp_rate']:.1f} % | "
        f"{s['ambiguous']} | {s['not_found']} | {s['pos_median_mm']:.2f} | {s['pos_p95_mm']:.2f} | "
        f"{s['disp_median_mm']:.2f} | {s['disp_p95_mm']:.2f} | "
        f"{s['yaw_median_deg']:.2f} | {s['yaw_p95_deg']:.2f} | {s['time_median_s']:.3f} | {s['time_max_s']:.3f} | "
        f"{s['cpu_median_s']:.3f} |\n" for s in summaries)
    ahead = ("| task | scenario | points | " + " | ".join(ALIGN_METHODS) + " |\n|" + "---|" * (3 + len(ALIGN_METHODS))
             + "\n")
    abody = "".join(f"| {a['task']} | {a['scenario']} | {a['points']} | "
                    + " | ".join(f"{a[k]:.3f}" for k in ALIGN_METHODS) + " |\n" for a in align)
    return (f"# Perception benchmark ({getattr(args, 'masks', 'classical')} backend, "
            f"{getattr(args, 'renderer', None) or 'default'} renderer)\n\n"
            f"{args.scenes} new scenes per task and scenario, "
            f"{args.demos} demonstrations each, seed {args.seed}, faults {args.faults}.\nMachine: {machine}.\n\n"
            "Methods: `plain` (prompts as given), `lapvc` (LAP-VC corrected prompts), `lapvc_undo` (and the "
            "shared shift it found undone in the poses); `depth` / `rgb_only`: the same images with and without "
            "depth.\n\n" + head + body
            + "\n## Alignment score (mean over Grasp / Use prompts; 1.0: a 12 mm disc about the point lies on "
              "the object's true top face)\n\n" + ahead + abody)


def main(argv=None) -> int:
    from tbbf_planner.data.render_drake import DEFAULT_RENDERER, RENDERERS
    from tbbf_planner.perception.backends import BACKENDS, DEFAULT_BACKEND

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.perception.benchmark", description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=20, help="new scenes per task and scenario")
    ap.add_argument("--demos", type=int, default=2, help="demonstrations per task and scenario")
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--tasks", default=None, help="comma-separated novel tasks (default: all five)")
    ap.add_argument("--scenarios", default="sim,com")
    ap.add_argument("--out", type=Path, default=Path("out/perception_benchmark"))
    ap.add_argument("--faults", default="none", help="comma-separated of none, calib, calib_large, grasp")
    ap.add_argument("--calibration-fault", action="store_true", help="the same as --faults calib")
    ap.add_argument("--rgb-only", action="store_true",
                    help="compare each scene registered with depth and without (the RGB-only path)")
    ap.add_argument("--masks", choices=BACKENDS, default=DEFAULT_BACKEND,
                    help="mask backend: classical (default) or yolo (the trained segmenter, models/perception/)")
    ap.add_argument("--renderer", choices=RENDERERS, default=DEFAULT_RENDERER,
                    help="renderer of both images: drake (the arm in view, self-filtered) or raycast (no arm)")
    args = ap.parse_args(argv)
    if args.calibration_fault:
        args.faults = "calib"
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logger.setLevel(logging.INFO)
    from tbbf_planner.machine import describe_machine
    from tbbf_planner.perception.faults import FAULTS

    faults = tuple(args.faults.split(","))
    bad = [f for f in faults if f not in FAULTS]
    if bad:
        ap.error(f"unknown fault(s) {bad}: expected some of {', '.join(FAULTS)}")
    tasks = args.tasks.split(",") if args.tasks else None
    summaries, rows, align = run_benchmark(args.scenes, n_demos=args.demos, seed=args.seed, tasks=tasks,
                                           scenarios=tuple(args.scenarios.split(",")), faults=faults,
                                           rgb_only=args.rgb_only, masks=args.masks, renderer=args.renderer)
    args.out.mkdir(parents=True, exist_ok=True)
    md = _markdown(summaries, align, describe_machine(), args)
    (args.out / "perception_benchmark.md").write_text(md)
    for name, table in (("perception_benchmark.csv", summaries), ("perception_objects.csv", rows),
                        ("perception_alignment.csv", align)):
        with open(args.out / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(table[0]) if table else ["task"])
            w.writeheader()
            w.writerows(table)
        with open(args.out / name, "a") as fh:
            fh.write(f"# machine: {describe_machine()}\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
