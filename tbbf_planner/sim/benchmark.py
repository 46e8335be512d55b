"""Simulation speed benchmark: ``python -m tbbf_planner.sim.benchmark [--repeat 6] [--html OUT.html]``, and
the contact-parameter sensitivity study: ``python -m tbbf_planner.sim.benchmark --sensitivity [TASK ...]``.

Simulates a ~60-s pick-and-place (the block carried back and forth ``repeat`` times) in a scene with
distractors from the library placed away from the path, for a few time steps and contact settings, and
prints a table: simulated time, wall time of the run loop and in total (build + planning + run), the
real-time factors (wall and CPU: on a shared machine the wall time also counts other jobs' turns), the
status, and the machine's load average.

``--sensitivity`` replays the seed-0 demonstration of each task (its own joint path, retimed, in its own
scene, judged by :func:`~tbbf_planner.sim.task_criteria.criteria_for_task` with the demonstration's
effects, :func:`~tbbf_planner.sim.effects.demo_effects`) under each contact setting of
:data:`SENSITIVITY` and prints a table: the verdict, the failed criteria, how far the lowest object sank
and the real-time factor.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time


def _scene_with_clutter(scene):
    from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
    from tbbf_planner.scene import SceneObject

    spots = [(0.30, 0.40), (0.55, 0.42), (0.75, 0.35), (0.30, -0.40), (0.55, -0.42), (0.75, -0.35)]
    extra = [SceneObject(spec, x, y, 0.3) for spec, (x, y) in zip(DISTRACTOR_LIBRARY, spots)]
    return dataclasses.replace(scene, objects=tuple(scene.objects) + tuple(extra))


#: (label, SimConfig keyword arguments, ContactConfig keyword arguments) of the sensitivity study
SENSITIVITY = (
    ("default", {}, {}),
    ("2-ms step", {"time_step": 0.002}, {}),
    ("6-ms step", {"time_step": 0.006}, {}),
    ("SAP near-rigid beta 1 (Drake's default)", {}, {"near_rigid_threshold": 1.0}),
    ("relaxation time 0.1 s (Drake's default)", {}, {"relaxation_time": 0.1}),
    ("table modulus x10", {}, {"table_modulus": 5e7}),
    ("object modulus / 5", {}, {"hydroelastic_modulus": 1e6}),
    ("no hydroelastic margin", {}, {"hydroelastic_margin": 0.0}),
)


def sensitivity(tasks: list[str], console) -> None:
    """The sensitivity table (module docstring) of ``tasks``."""
    from rich.table import Table

    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.scene import Scene
    from tbbf_planner.sim import ContactConfig, SimConfig, simulate
    from tbbf_planner.sim.effects import demo_effects
    from tbbf_planner.sim.task_criteria import criteria_for_task
    from tbbf_planner.timing import retime
    from tbbf_planner.trajectory import JointPath

    table = Table(title="verdicts against the contact parameters (seed-0 demonstrations replayed)")
    for col in ("task", "setting", "status", "failed criteria", "lowest z [mm]", "x real time (CPU)"):
        table.add_column(col)
    for task in tasks:
        demo = generate_demonstration(task, "sim", 0)
        scene = Scene.from_dict(demo.scene)
        traj = retime(JointPath.from_demonstration(demo, stride=2)).trajectory
        crit = criteria_for_task(task, scene, traj, effects=demo_effects(demo))
        for label, top, contact in SENSITIVITY:
            r = simulate(scene, traj, criteria=crit, config=SimConfig(contact=ContactConfig(**contact), **top))
            low = min(float(P[:, 2, 3].min()) for P in r.log.object_poses.values()) if r.log is not None else float("nan")
            failed = ", ".join(c.name for c in r.failed()) or (r.diagnosis[0] if r.diagnosis else "-")
            row = (task, label, r.status.value, failed, f"{low * 1e3:.2f}",
                   f"{r.metrics.get('real_time_factor_cpu', float('nan')):.2f}")
            console.print(" | ".join(row), highlight=False)  # each row as it is done: the study takes a while
            table.add_row(*row)
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # started as a program: glibc's tcache sized for Drake's simulation (see _runtime)
        from tbbf_planner._runtime import tune_allocator

        tune_allocator()
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=6, help="carries of the block (6 gives about 57 s)")
    p.add_argument("--html", metavar="OUT.html", help="also time a run that records a replay here")
    p.add_argument("--compliant", action="store_true", help="also time compliant hydroelastic objects")
    p.add_argument("--time-steps", nargs="*", type=float, metavar="S", default=[0.002, 0.003],
                   help="plant steps (s) timed besides the default one (default: 0.002 0.003; none: the default "
                        "step only)")
    p.add_argument("--sensitivity", nargs="*", metavar="TASK",
                   help="run the contact-parameter sensitivity study instead (default tasks: paper_stamping, "
                        "board_rolling, foam_block_flipping)")
    args = p.parse_args(argv)

    from rich.console import Console
    from rich.table import Table

    if args.sensitivity is not None:
        sensitivity(args.sensitivity or ["paper_stamping", "board_rolling", "foam_block_flipping"], Console())
        return 0
    if any(ts <= 0 for ts in args.time_steps):
        p.error("--time-steps: each step must be > 0 s")

    from tbbf_planner.sim import ContactConfig, SimConfig, pick_place_example, simulate

    ex = pick_place_example(repeat=args.repeat)
    scene = _scene_with_clutter(ex.scene)
    default = SimConfig()
    configs = [(f"{default.time_step * 1e3:g} ms (default)", default, None)]
    configs += [(f"{ts * 1e3:g} ms", SimConfig(time_step=ts), None) for ts in args.time_steps
                if ts != default.time_step]
    if args.compliant:
        compliant = SimConfig(time_step=0.002, contact=ContactConfig(compliant_objects=True))
        configs.append(("2 ms, compliant hydroelastic objects", compliant, None))
    if args.html:
        configs.append((f"{default.time_step * 1e3:g} ms, with HTML replay", default, args.html))
    table = Table(title=f"simulation speed: {ex.traj.duration:.1f}-s task, {len(scene.objects)} objects, "
                        f"{os.cpu_count()} CPUs")
    for col in ("setting", "sim [s]", "loop wall [s]", "loop x real time", "loop CPU x real time",
                "total wall [s]", "total x real time", "status", "load avg"):
        table.add_column(col)
    for name, cfg, html in configs:
        t0 = time.perf_counter()
        r = simulate(scene, ex.traj, config=cfg, html=html)
        wall = time.perf_counter() - t0
        m = r.metrics
        table.add_row(name, f"{m['sim_time']:.1f}", f"{m['wall_time']:.1f}", f"{m['real_time_factor']:.2f}",
                      f"{m['real_time_factor_cpu']:.2f}", f"{wall:.1f}", f"{m['sim_time'] / wall:.2f}",
                      r.status.value, f"{os.getloadavg()[0]:.1f}")
    Console().print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
