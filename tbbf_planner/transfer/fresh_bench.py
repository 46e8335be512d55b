"""Transfers of fresh problems: per novel task and scenario, a demonstration drawn from its own generator
seed and a layout drawn from the same seed without the planner's reachability filter (the objects on the
table, apart, each reachable from above by the hand: the layout sampler's own check), solved once each.

``python -m tbbf_planner.transfer.fresh_bench --seeds 101 102 ... [--durations 30 60 120] [--all-seeds]
[--time-limit S] [--time-clock work|cpu|wall] [--out DIR]`` prints one line per problem (status, CPU and
wall-clock seconds of the ``solve`` call, the work it charged, attempts, the presolve's verdict), then the CPU-time median / 95th percentile / maximum
per demonstration length and task (:func:`group_summary`) and over all, and writes ``fresh_bench.json``
and ``fresh_bench.md`` (machine noted). ``--time-clock`` says what the budget counts (solve's
``time_clock``: deterministic work-seconds by default); each row keeps the budget used (``work_ws``: ws
on the work clock, s on a clock) and ``path_sha1``, a digest of the joint path's knots (bit for bit), so
two runs can be compared plan for plan. Seeds are used in turn over (task, scenario): with ten seeds each
of the ten problems has its own; with ``--all-seeds`` every problem is drawn with every seed. A seed whose
demonstration the generator cannot make at a length is listed as ``generation_failed`` and not timed. The layout is drawn as the regression suite draws one
(``tbbf_planner.evaluation.suite.new_layout_poses(..., check_transfer=False)``: the same random stream),
so a problem here is the suite's unfiltered layout of that seed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from tbbf_planner.transfer.budget import BUDGET_CLOCKS

__all__ = ["fresh_problem", "group_summary", "main", "path_digest", "summary"]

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


def group_summary(rows: list[dict]) -> list[str]:
    """One line per (demonstration length, task) and per length over all tasks: the problems, the
    statuses and the CPU seconds' median / 95th percentile / maximum (rows without ``cpu_s`` left out)."""
    timed = [r for r in rows if "cpu_s" in r]
    out = []
    for dur in sorted({r["duration_s"] for r in timed}):
        at = [r for r in timed if r["duration_s"] == dur]
        for task in sorted({r["task"] for r in at}) + ["all"]:
            sel = at if task == "all" else [r for r in at if r["task"] == task]
            s = summary(sel)
            st = ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items()))
            out.append(f"{dur:g}-s {task:<20} n {s['n']:3d}  CPU s median {s['cpu_s']['median']:6.2f}  p95 "
                       f"{s['cpu_s']['p95']:6.2f}  max {s['cpu_s']['max']:6.2f}  ({st})")
    return out


def main(argv=None) -> int:
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.machine import describe_machine
    from tbbf_planner.transfer.solve import solve

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.transfer.fresh_bench")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--durations", "--duration", type=float, nargs="+", default=[60.0],
                    help="demonstration lengths, s (each problem drawn at each)")
    ap.add_argument("--all-seeds", action="store_true", help="every problem with every seed")
    ap.add_argument("--time-limit", type=float, default=None, help="the transfer's budget, s (default: solve's)")
    ap.add_argument("--time-clock", choices=BUDGET_CLOCKS, default=None,
                    help="what --time-limit counts: deterministic work-seconds ('work', solve's default) or this "
                         "process's CPU time ('cpu') or the wall-clock time ('wall'), which depend on the load")
    ap.add_argument("--out", type=Path, default=Path("out/fresh_bench"))
    a = ap.parse_args(argv)
    opts = {} if a.time_limit is None else {"time_limit": a.time_limit}
    if a.time_clock is not None:
        opts["time_clock"] = a.time_clock
    rows = []
    for dur in a.durations:
        for task, sc, seed in _draws(NOVEL_TASKS, a.seeds, a.all_seeds):
            row = _solve_one(task, sc, seed, dur, opts, solve)
            rows.append(row)
            if "cpu_s" not in row:
                print(f"{dur:g}-s {task:<20} {sc:<3} seed {seed:<5} {row['status']}: {row['message'][:120]}", flush=True)
                continue
            print(f"{dur:g}-s {task:<20} {sc:<3} seed {seed:<5} {row['status']:<16} cpu {row['cpu_s']:6.2f} s  wall "
                  f"{row['wall_s']:6.2f} s  used {row['work_ws']:6.2f}  attempts {row['attempts']}  presolve "
                  f"{row['presolve']}", flush=True)
    groups = group_summary(rows)
    print("\n".join(groups))
    rows_t = [r for r in rows if "cpu_s" in r]
    s = summary(rows_t)
    machine = describe_machine()
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "fresh_bench.json").write_text(json.dumps({"machine": machine, "rows": rows, "summary": s}, indent=1))
    md = [f"# Fresh transfer problems\n\nMachine: {machine}\n\nBudget clock: {a.time_clock or 'work'}\n",
          "| length s | task | scenario | seed | status | cpu s | wall s | used | path |",
          "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['duration_s']:g} | {r['task']} | {r['scenario']} | {r['seed']} | {r['status']} | "
           f"{r.get('cpu_s', float('nan')):.2f} | {r.get('wall_s', float('nan')):.2f} | "
           f"{r.get('work_ws', float('nan')):.2f} | {r.get('path_sha1', '-')[:12]} |" for r in rows]
    md += ["", "```", *groups, "```"]
    md += ["", f"statuses: {s['statuses']}; CPU s median {s['cpu_s']['median']:.2f}, p95 {s['cpu_s']['p95']:.2f}, "
           f"max {s['cpu_s']['max']:.2f}"]
    (a.out / "fresh_bench.md").write_text("\n".join(md) + "\n")
    print(md[-1])
    return 0


def _draws(tasks, seeds: list[int], all_seeds: bool) -> list[tuple[str, str, int]]:
    """``(task, scenario, seed)`` of each problem: seeds in turn over (task, scenario), or every seed for each."""
    pairs = [(t, sc) for t in tasks for sc in ("sim", "com")]
    if all_seeds:
        return [(t, sc, s) for s in seeds for t, sc in pairs]
    return [(t, sc, seeds[i % len(seeds)]) for i, (t, sc) in enumerate(pairs)]


def _solve_one(task: str, scenario: str, seed: int, duration: float, opts: dict, solve) -> dict:
    """The row of one fresh problem (``generation_failed``, untimed, where its demonstration cannot be made)."""
    from tbbf_planner.errors import TbbfError

    row = {"task": task, "scenario": scenario, "seed": seed, "duration_s": float(duration)}
    try:
        prob = fresh_problem(task, scenario, seed, duration)
    except TbbfError as exc:
        return dict(row, status="generation_failed", message=str(exc)[:300])
    t0, c0 = time.perf_counter(), time.process_time()
    r = solve(prob, **opts)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    pre = r.stats.get("presolve") or {}
    return dict(row, status=r.status.value, cpu_s=cpu, wall_s=wall, work_ws=float(r.stats.get("time_used_s", float("nan"))),
                path_sha1=path_digest(r.path), attempts=r.stats.get("attempts"),
                presolve="infeasible" if pre.get("infeasible") else "-", message=r.message[:300])


def path_digest(path) -> str:
    """SHA-1 of a joint path's knots (``path.q`` as float64, bit for bit); ``"-"`` for no path."""
    if path is None:
        return "-"
    return hashlib.sha1(np.ascontiguousarray(np.asarray(path.q, dtype=np.float64)).tobytes()).hexdigest()


if __name__ == "__main__":
    raise SystemExit(main())
