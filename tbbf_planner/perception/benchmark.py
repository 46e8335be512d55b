"""Perception benchmark: register the task objects of the five novel tasks in fresh new scenes.

``python -m tbbf_planner.perception.benchmark --scenes N [--demos K] [--seed S] [--out DIR]``

Per task and scenario (``sim``: task objects only; ``com``: with the demonstration's clutter), ``K``
demonstrations are generated (seeds ``S + j``), and ``N`` new layouts are drawn (seeded from ``S``, the task,
the scenario and the scene's number: seeds no other part of the project uses) and rendered as new-scene
images (changed lighting, sensor noise, depth-sensor model: :func:`render_new_scene`); scene ``i`` is
registered against demonstration ``i mod K``.

Per object of a Grasp / Use / Release segment:

* right object: the registration's position lies within 3 cm of the named object's true position and
  nearer to it than to any other object of the scene; an ambiguous match counts as a miss and is
  counted on its own (``ambiguous``), as is an object not found (``not found``);
* on right objects: position error (m, x-y), and for boxes the yaw error modulo the box's half-turn
  symmetry (cylinders have none to measure);
* ``--calibration-fault``: both images are rendered by a camera whose pose differs from the calibrated one
  (a random turn of up to 1 degree and a shift of up to 5 mm per scene) while perception is given the
  calibrated one — the issue's hand-eye calibration fault (scenario ``sim+calib`` / ``com+calib``);
* time per scene: the wall time of the registration (both segmentations, matching, poses), s, and its
  CPU time (all threads of the process; on a shared machine the wall time also counts other jobs).

Writes ``perception_benchmark.md`` (one table, the machine named), ``perception_benchmark.csv`` (the same
summary) and ``perception_objects.csv`` (one row per object and scene); each CSV ends with a
``# machine:`` line.
The ground truth is read only here, to score; the registration gets images, depth, camera and prompts.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import time
from pathlib import Path

import numpy as np

__all__ = ["run_benchmark", "score_registration", "main"]

logger = logging.getLogger(__name__)

#: m and degrees: the largest hand-eye calibration error the fault scenario injects (issue 21)
CALIB_ERROR = (0.005, 1.0)
#: m: a registered position this close to the named object (and nearest to it) is the right object.
RIGHT_RADIUS = 0.03
_SCEN_ID = {"sim": 1, "com": 2}


def _yaw_err(a: float, b: float) -> float:
    """|a - b| modulo a half turn, rad."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def score_registration(reg, true_scene) -> list[dict]:
    """One row per registered object: right / ambiguous / not found, position and yaw errors."""
    rows = []
    for o in reg.objects:
        row = {"object": o.name, "status": o.status.value, "method": o.method, "right": False,
               "pos_err": math.nan, "yaw_err": math.nan, "yaw_sift_err": math.nan, "yaw_footprint_err": math.nan,
               "shape": o.shape, "inliers": o.match.get("inliers", 0)}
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
        rows.append(row)
    return rows


def _miscalibrated(scene, rng: np.random.Generator):
    """``scene`` seen by the real camera of a hand-eye calibration that is off by up to ``CALIB_ERROR``:
    the camera pose turned by a random axis-angle of at most 1 degree and moved by up to 5 mm."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    max_p, max_deg = CALIB_ERROR
    axis = rng.normal(size=3)
    rot = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.radians(rng.uniform(-max_deg, max_deg)))
    X = scene.camera.X_BC.copy()
    X[:3, :3] = rot.as_matrix() @ X[:3, :3]
    X[:3, 3] += rng.uniform(-max_p, max_p, 3)
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, X_BC=X))


def _faulty_views(demo, new, rng: np.random.Generator):
    """Both images re-rendered by the same miscalibrated camera; each keeps the calibrated camera."""
    import dataclasses

    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render import render
    from tbbf_planner.perception.scene_image import render_new_scene

    demo_scene = demo.scene_obj()
    true_cam = _miscalibrated(demo_scene, rng).camera
    shot = render(dataclasses.replace(demo_scene, camera=true_cam), rng=rng)  # the demonstration's lighting
    demo = dataclasses.replace(demo, image=shot.rgb, depth=simulate_depth_sensor(shot.depth, rng))
    img = render_new_scene(dataclasses.replace(new, camera=true_cam), rng)
    return demo, dataclasses.replace(img, camera=new.camera)


def _scenes(task: str, scenario: str, n: int, n_demos: int, seed: int, faults: bool = False):
    """(demo, true new scene, new-scene image) for scene 0..n-1 of a task and scenario; with ``faults``
    both images come from a miscalibrated camera (:func:`_miscalibrated`)."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import TASKS, get_task, task_objects
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.scene import Scene

    spec = get_task(task)
    demos = [generate_demonstration(task, scenario, seed + j, index=0) for j in range(n_demos)]
    task_id = list(TASKS).index(task)
    for i in range(n):
        demo = demos[i % n_demos]
        scene = Scene.from_dict(demo.scene)
        clutter = [o.spec for o in scene.objects if o.name not in spec.object_names]
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3571, task_id, _SCEN_ID[scenario], i]))
        kw = {"distractors": clutter} if scenario == "com" and clutter else {}
        new = sample_layout(task_objects(spec), scenario, rng, **kw)
        if faults:
            demo_f, img = _faulty_views(demo, new, rng)
            yield demo_f, new, img
        else:
            yield demo, new, render_new_scene(new, rng)


def _summary(task: str, scenario: str, rows: list[dict], times: list[float]) -> dict:
    n = len(rows)
    pos = np.array([r["pos_err"] for r in rows if r["right"]])
    yaw = np.array([r["yaw_err"] for r in rows if r["right"] and not math.isnan(r["yaw_err"])])

    def q(a, p, scale):
        return float(np.percentile(a, p) * scale) if len(a) else math.nan

    return {"task": task, "scenario": scenario, "objects": n, "right_rate": sum(r["right"] for r in rows) / max(n, 1),
            "ambiguous": sum(r["status"] == "ambiguous" for r in rows),
            "not_found": sum(r["status"] in ("not_found", "not_in_demo") for r in rows),
            "pos_median_mm": q(pos, 50, 1e3), "pos_p95_mm": q(pos, 95, 1e3),
            "yaw_median_deg": q(yaw, 50, 180 / math.pi), "yaw_p95_deg": q(yaw, 95, 180 / math.pi),
            "time_median_s": float(np.median([w for w, _ in times])) if times else math.nan,
            "time_max_s": float(np.max([w for w, _ in times])) if times else math.nan,
            "cpu_median_s": float(np.median([c for _, c in times])) if times else math.nan, "scenes": len(times)}


def run_benchmark(n_scenes: int, *, n_demos: int = 2, seed: int = 910_000, tasks=None,
                  scenarios=("sim", "com"), faults: bool = False) -> tuple[list[dict], list[dict]]:
    """(summary rows per task and scenario, per-object rows) of the benchmark (module docstring)."""
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.perception.api import register_demonstration

    summaries, all_rows = [], []
    for scenario in scenarios:
        for task in tasks or NOVEL_TASKS:
            rows, times = [], []
            for i, (demo, new, image) in enumerate(_scenes(task, scenario, n_scenes, n_demos, seed, faults)):
                t0, c0 = time.perf_counter(), time.process_time()
                reg = register_demonstration(demo, image)
                times.append((time.perf_counter() - t0, time.process_time() - c0))
                for r in score_registration(reg, new):
                    rows.append({"task": task, "scenario": scenario, "scene": i, **r})
            summaries.append(_summary(task, scenario + ("+calib" if faults else ""), rows, times))
            all_rows += rows
            logger.info("%s %s: %s", task, scenario, summaries[-1])
    return summaries, all_rows


def _markdown(summaries: list[dict], machine: str, args) -> str:
    head = ("| task | scenario | objects | right | ambiguous | not found | pos median mm | pos p95 mm | "
            "yaw median deg | yaw p95 deg | wall median s | wall max s | CPU median s |\n|" + "---|" * 13 + "\n")
    body = "".join(
        f"| {s['task']} | {s['scenario']} | {s['objects']} | {100 * s['right_rate']:.1f} % | {s['ambiguous']} | "
        f"{s['not_found']} | {s['pos_median_mm']:.2f} | {s['pos_p95_mm']:.2f} | {s['yaw_median_deg']:.2f} | "
        f"{s['yaw_p95_deg']:.2f} | {s['time_median_s']:.3f} | {s['time_max_s']:.3f} | {s['cpu_median_s']:.3f} |\n"
        for s in summaries)
    return (f"# Perception benchmark (classical backend)\n\n{args.scenes} new scenes per task and scenario, "
            f"{args.demos} demonstrations each, seed {args.seed}.\nMachine: {machine}.\n\n" + head + body)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.perception.benchmark", description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=20, help="new scenes per task and scenario")
    ap.add_argument("--demos", type=int, default=2, help="demonstrations per task and scenario")
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--tasks", default=None, help="comma-separated novel tasks (default: all five)")
    ap.add_argument("--scenarios", default="sim,com")
    ap.add_argument("--out", type=Path, default=Path("out/perception_benchmark"))
    ap.add_argument("--calibration-fault", action="store_true",
                    help="both images from a camera whose hand-eye calibration is off (up to 5 mm, 1 deg)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logger.setLevel(logging.INFO)
    from tbbf_planner.machine import describe_machine

    tasks = args.tasks.split(",") if args.tasks else None
    summaries, rows = run_benchmark(args.scenes, n_demos=args.demos, seed=args.seed, tasks=tasks,
                                    scenarios=tuple(args.scenarios.split(",")), faults=args.calibration_fault)
    args.out.mkdir(parents=True, exist_ok=True)
    md = _markdown(summaries, describe_machine(), args)
    (args.out / "perception_benchmark.md").write_text(md)
    for name, table in (("perception_benchmark.csv", summaries), ("perception_objects.csv", rows)):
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
