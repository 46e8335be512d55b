"""The regression suite: the five novel tasks, each a one-shot demonstration transferred to a new
SimScenario and a new ComScenario layout.

``python -m tbbf_planner.evaluation.suite make [--out problems/novel] [--seed 0]`` writes one problem
YAML per task and scenario. The files are tiny and reproducible: the demonstration is a generator spec
(task, scenario, seed, index), the new layout a list of object poses sampled with the given seed (in
ComScenario the distractors move too). ``python -m tbbf_planner.evaluation.suite run`` solves, retimes
and simulates every problem of a folder and prints a table.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import logging

import numpy as np

__all__ = ["LAYOUT_MODES", "new_layout_poses", "unreachable_objects", "make_suite", "run_suite"]

log = logging.getLogger(__name__)

SUITE_DIR = Path(__file__).resolve().parents[2] / "problems" / "novel"


#: layouts drawn by :func:`new_layout_poses` before it gives up on finding a reachable one
MAX_LAYOUT_TRIES = 40


#: how :func:`new_layout_poses` filters its draws: ``planner`` keeps layouts the planner's own reachability
#: check accepts; ``geometric`` keeps any layout inside the arm's geometric reach with non-overlapping objects
LAYOUT_MODES = ("planner", "geometric")


def new_layout_poses(demo, seed: int, *, kin=None, check_transfer: bool = True,
                     layouts: str = "planner") -> dict[str, list[float]]:
    """A new random layout of the demonstration's objects (task objects and, in ComScenario, its
    distractors): object -> [x m, y m, yaw rad], non-overlapping, reachable from above, and — with
    ``check_transfer`` — one the Panda can do the demonstrated task in.

    Like the paper's benchmark, which places the objects within the robot's reach, a drawn layout is kept
    only if, for every object a Grasp / Use / Release acts on, some grasp its shape's symmetry allows makes
    the object-relative keyframes and tool path of those segments reachable: inverse kinematics follows
    them continuously, inside the joint margins and speed limits
    (:func:`tbbf_planner.transfer.grasp_search.reachable_turns`). A flip-pad far from the base, for example,
    puts one of the foam-block flips (the hand turned to point back at the robot) out of reach whichever
    way round the pad is taken; such a layout is drawn again from the same generator, so the result stays
    a function of ``seed``. The check uses no solve: whether the planner then finds the path is what the
    benchmark measures.

    ``layouts="geometric"`` draws without the planner's help: one draw of
    :func:`~tbbf_planner.data.layouts.sample_layout` inside
    :data:`~tbbf_planner.data.layouts.GEOMETRIC_WORKSPACE` with no reachability check at all (the arm's
    reach, the table and non-overlap alone); what the planner then makes of it is the measurement."""
    from tbbf_planner.data.generator import top_down_reachable
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.data.layouts import GEOMETRIC_WORKSPACE, sample_layout

    if layouts not in LAYOUT_MODES:
        raise ValidationError(f"layouts = {layouts!r}", field="layouts", expected=" or ".join(LAYOUT_MODES))
    task = get_task(demo.meta["task"])
    scene = demo.scene_obj()
    specs = task_objects(task)
    names = set(task.object_names)
    distractors = [o.spec for o in scene.objects if o.spec.name not in names]
    scenario = demo.meta.get("scenario", "sim")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    kw = {"distractors": distractors} if scenario == "com" and distractors else {}
    if layouts == "geometric":
        new = sample_layout(specs, scenario, rng, workspace=GEOMETRIC_WORKSPACE, **kw)
        return {o.spec.name: [round(float(o.x), 4), round(float(o.y), 4), round(float(o.yaw), 4)] for o in new.objects}
    kin = kin or PandaKinematics()
    for attempt in range(MAX_LAYOUT_TRIES if check_transfer else 1):
        new = sample_layout(specs, scenario, rng, reachable=top_down_reachable(kin), **kw)
        poses = {o.spec.name: [round(float(o.x), 4), round(float(o.y), 4), round(float(o.yaw), 4)]
                 for o in new.objects}
        if not check_transfer:
            return poses
        blocked = unreachable_objects(demo, poses, kin)
        if not blocked:
            return poses
        log.info("layout %d of seed %s rejected: %s out of reach", attempt, seed, ", ".join(blocked))
    raise ValidationError(f"no reachable layout in {MAX_LAYOUT_TRIES} draws (last blocked by {', '.join(blocked)})",
                          field="seed", expected="a task whose objects can be placed within the Panda's reach")


def unreachable_objects(demo, poses, kin=None) -> list[str]:
    """The objects of a layout (``poses`` as :func:`new_layout_poses` returns) whose Grasp / Use /
    Release keyframes and path no symmetric grasp makes reachable (empty: the layout is doable)."""
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer import make_problem
    from tbbf_planner.transfer.grasp_search import reachable_turns

    kin = kin or PandaKinematics()
    turns = reachable_turns(make_problem(demo, poses), kin)
    return [k for k, v in turns.items() if not v]


def make_suite(out: Path = SUITE_DIR, seed: int = 0, tasks=None) -> list[Path]:
    """Write the suite's problem files (see the module docstring); returns their paths."""
    import yaml

    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.data.tasks import NOVEL_TASKS

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in tasks or NOVEL_TASKS:
        for scenario in ("sim", "com"):
            spec = {"task": task, "scenario": scenario, "seed": seed, "index": 0, "duration": 60.0}
            demo = generate_demonstration(task, scenario, seed, index=0)
            poses = new_layout_poses(demo, seed)
            doc = {"demo": {"generate": spec}, "new_poses": poses, "backend": {"name": "casadi"}}
            path = out / f"{task}_{scenario}.yaml"
            text = (f"# {task.replace('_', ' ')}: one-shot {scenario} demonstration (seed {seed}) transferred to a\n"
                    f"# new layout sampled with seed {seed}. Regenerate: python -m tbbf_planner.evaluation.suite make\n")
            path.write_text(text + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
            paths.append(path)
    return paths


def run_suite(folder: Path = SUITE_DIR, out: Path = Path("out/suite"), *, simulate: bool = True) -> list[dict]:
    """Solve, retime and simulate every problem of ``folder``; one summary row per problem."""
    from tbbf_planner.pipeline import run_problem

    rows = []
    for p in sorted(Path(folder).glob("*.yaml")):
        res = run_problem(p, out / p.stem, simulate=simulate, plots=False)
        row = {"problem": p.stem, **res.to_dict()}
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.evaluation.suite")
    sub = ap.add_subparsers(dest="cmd", required=True)
    mk = sub.add_parser("make")
    mk.add_argument("--out", type=Path, default=SUITE_DIR)
    mk.add_argument("--seed", type=int, default=0)
    rn = sub.add_parser("run")
    rn.add_argument("--folder", type=Path, default=SUITE_DIR)
    rn.add_argument("--out", type=Path, default=Path("out/suite"))
    args = ap.parse_args(argv)
    if args.cmd == "make":
        for p in make_suite(args.out, args.seed):
            print(p)
        return 0
    from rich.console import Console
    from rich.table import Table

    rows = run_suite(args.folder, args.out)
    table = Table(title="regression suite")
    for col in ("problem", "transfer", "timing", "simulation", "duration [s]", "failed criteria", "times [s]"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["problem"], r["transfer"], r["timing"], r["simulation"], f"{r.get('duration_s', math.nan):.1f}",
                      ", ".join(r.get("failed_criteria", [])),
                      " ".join(f"{k} {v:.1f}" for k, v in r["times_s"].items()))
    Console().print(table)
    return 0 if all(r["success"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
