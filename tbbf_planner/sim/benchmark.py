"""Simulation speed benchmark: ``python -m tbbf_planner.sim.benchmark [--repeat 6] [--html OUT.html]``.

Simulates a ~60-s pick-and-place (the block carried back and forth ``repeat`` times) in a scene with
distractors from the library placed away from the path, for a few time steps and contact settings, and
prints a table: simulated time, wall time of the run loop and in total (build + planning + run), the
real-time factors (wall and CPU: on a shared machine the wall time also counts other jobs' turns), the
status, and the machine's load average.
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


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # started as a program: glibc's tcache sized for Drake's simulation (see _runtime)
        from tbbf_planner._runtime import tune_allocator

        tune_allocator()
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=6, help="carries of the block (6 gives about 57 s)")
    p.add_argument("--html", metavar="OUT.html", help="also time a run that records a replay here")
    p.add_argument("--compliant", action="store_true", help="also time compliant hydroelastic objects")
    args = p.parse_args(argv)

    from rich.console import Console
    from rich.table import Table

    from tbbf_planner.sim import ContactConfig, SimConfig, pick_place_example, simulate

    ex = pick_place_example(repeat=args.repeat)
    scene = _scene_with_clutter(ex.scene)
    default = SimConfig()
    configs = [(f"{default.time_step * 1e3:g} ms, point (default)", default, None)]
    configs += [(f"{ts * 1e3:g} ms, point", SimConfig(time_step=ts), None) for ts in (0.002, 0.003, 0.004)
                if ts != default.time_step]
    if args.compliant:
        compliant = SimConfig(time_step=0.002, contact=ContactConfig(compliant_objects=True))
        configs.append(("2 ms, compliant hydroelastic objects", compliant, None))
    if args.html:
        configs.append((f"{default.time_step * 1e3:g} ms, point, with HTML replay", default, args.html))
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
