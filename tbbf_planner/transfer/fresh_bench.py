"""Transfers of fresh problems: per novel task and scenario, a demonstration drawn from its own generator
seed and a layout drawn from the same seed without the planner's reachability filter (the objects on the
table, apart, each reachable from above by the hand: the layout sampler's own check), solved once each.

``python -m tbbf_planner.transfer.fresh_bench --seeds 101 102 ... [--time-limit S] [--out DIR]`` prints
one line per problem (status, CPU and wall-clock seconds of the ``solve`` call, attempts, the presolve's
verdict) and the CPU-time median / 95th percentile / maximum, and writes ``fresh_bench.json`` and
``fresh_bench.md`` (machine noted). Seeds are used in turn over (task, scenario): with ten seeds each of
the ten problems has its own. The layout is drawn as the regression suite draws one
(``tbbf_planner.evaluation.suite.new_layout_poses(..., check_transfer=False)``: the same random stream),
so a problem here is the suite's unfiltered layout of that seed.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

__all__ = ["fresh_problem", "main", "summary"]

log = logging.getLogger(__name__)


def fresh_problem(task: str, scenario: str, seed: int, duration: float = 60.0):
    """The transfer problem of ``task`` / ``scenario`` with the demonstration and the layout of ``seed``."""
    from tbbf_planner.data.generator import top_down_reachable
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import _generated, make_problem

    demo = _generated(task, scenario, int(seed), 0, float(duration))
    spec = get_task(demo.meta["task"])
    names = set(spec.object_names)
    distractors = [o.spec for o in demo.scene_obj().objects if o.spec.name not in names]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    kw = {"distractors": distractors} if scenario == "com" and distractors else {}
    new = sample_layout(task_objects(spec), scenario, rng, reachable=top_down_reachable(PandaKinematics()), **kw)
    return make_problem(demo, {o.spec.name: [round(float(o.x), 4), round(float(o.y), 4), round(float(o.yaw), 4)]
                               for o in new.objects})


def summary(rows: list[dict]) -> dict:
    """Statuses (counts) and the CPU / wall-clock seconds' median, 95th percentile and maximum."""
    out: dict = {"n": len(rows), "statuses": {}}
    for r in rows:
        out["statuses"][r["status"]] = out["statuses"].get(r["status"], 0) + 1
    for key in ("cpu_s", "wall_s"):
        v = np.array([r[key] for r in rows], float)
        if v.size:
            out[key] = {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
    return out


def main(argv=None) -> int:
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.machine import describe_machine
    from tbbf_planner.transfer.solve import solve

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.transfer.fresh_bench")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--duration", type=float, default=60.0, help="demonstration length, s")
    ap.add_argument("--time-limit", type=float, default=None, help="the transfer's budget, s (default: solve's)")
    ap.add_argument("--out", type=Path, default=Path("out/fresh_bench"))
    a = ap.parse_args(argv)
    opts = {} if a.time_limit is None else {"time_limit": a.time_limit}
    rows = []
    i = 0
    for task in NOVEL_TASKS:
        for sc in ("sim", "com"):
            seed = a.seeds[i % len(a.seeds)]
            i += 1
            prob = fresh_problem(task, sc, seed, a.duration)
            t0, c0 = time.perf_counter(), time.process_time()
            r = solve(prob, **opts)
            pre = r.stats.get("presolve") or {}
            row = {"task": task, "scenario": sc, "seed": seed, "status": r.status.value,
                   "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0,
                   "attempts": r.stats.get("attempts"), "presolve": "infeasible" if pre.get("infeasible") else "-",
                   "message": r.message[:300]}
            rows.append(row)
            print(f"{task:<20} {sc:<3} seed {seed:<5} {row['status']:<16} cpu {row['cpu_s']:6.2f} s  wall "
                  f"{row['wall_s']:6.2f} s  attempts {row['attempts']}  presolve {row['presolve']}", flush=True)
    s = summary(rows)
    machine = describe_machine()
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "fresh_bench.json").write_text(json.dumps({"machine": machine, "rows": rows, "summary": s}, indent=1))
    md = [f"# Fresh transfer problems\n\nMachine: {machine}\n", "| task | scenario | seed | status | cpu s | wall s |",
          "|---|---|---|---|---|---|"]
    md += [f"| {r['task']} | {r['scenario']} | {r['seed']} | {r['status']} | {r['cpu_s']:.2f} | {r['wall_s']:.2f} |"
           for r in rows]
    md += ["", f"statuses: {s['statuses']}; CPU s median {s['cpu_s']['median']:.2f}, p95 {s['cpu_s']['p95']:.2f}, "
           f"max {s['cpu_s']['max']:.2f}"]
    (a.out / "fresh_bench.md").write_text("\n".join(md) + "\n")
    print(md[-1])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
