"""Success-rate benchmark of the whole planner on random new layouts (the paper's Table III setting).

For each novel task and scenario, the one-shot demonstration (seed 0) is transferred to ``--layouts``
random new layouts (every object moved, distractors too in ComScenario), retimed and simulated.
Printed as a table and written to ``OUT/benchmark.csv`` and ``OUT/benchmark.md`` with the machine noted;
finished runs are cached in ``OUT/runs/`` (resumable). Failures are attributed to the stage that
failed first (transfer, timing, simulation) and, for simulation, to the criteria that failed. A failed
transfer whose layout blocks a demonstrated grasp — under every symmetric grasp the hand (or the link-7
flange it sits on) at the keyframes lies inside another object or short of its clearance from it
(:func:`tbbf_planner.transfer.grasp_search.blocked_objects`) — is counted as such
(``blocked_layouts``); it stays a failure.

    python -m tbbf_planner.evaluation.benchmark --layouts 20 --out out/bench_success

Two processes on a 2-core machine: ``--shard 0/2`` and ``--shard 1/2`` on the same ``--out``; then run it
once more without ``--shard`` (everything is cached) to write the complete table.

This is the seed-0 continuity table: each run is a trial of :mod:`tbbf_planner.evaluation.harness` with
the demonstration's seed fixed at 0. The headline figures come from fresh demonstrations, one per trial:
``tbbf evaluate``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from tbbf_planner.evaluation.harness import SIM_WALL_MIN, SIM_WALL_PER_S  # noqa: F401 - the runs' simulation limits
from tbbf_planner.machine import describe_machine

__all__ = ["run_benchmark"]




def run_one(task: str, scenario: str, layout: int, out: Path) -> dict:
    """One run of the seed-0 table: the harness's trial with the demonstration's generator seed fixed at 0
    and the layout drawn with seed 1000 + ``layout`` by the planner's reachability filter, run in this
    process into ``out``; the row in this table's columns."""
    from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, run_trial

    trial = Trial(task, scenario, int(layout), demo_seed=0, layout_seed=1000 + int(layout))
    r = run_trial(trial, EvaluationConfig(segments="oracle", poses="oracle", layouts="planner"), out)
    return {"task": task, "scenario": scenario, "layout": layout, "success": r["success"],
            "transfer": r["transfer"], "timing": r["timing"], "simulation": r["simulation"],
            "plan_s": r["solve_s"], "retime_s": r["retime_s"], "sim_wall_s": r["sim_wall_s"], "wall_s": r["wall_s"],
            # the simulation loop's own CPU seconds: unlike wall time, not inflated by other jobs' turns
            "sim_cpu_s": r["sim_cpu_s"], "duration_s": r["duration_s"], "demo_duration_s": r["demo_duration_s"],
            "failed_criteria": r["failed_criteria"],
            # objects whose demonstrated grasp the layout's other objects block, whichever way round
            # (the hand at the keyframes short of its clearance from another object): 'object:other;...'
            "blocked_by": r["blocked_by"],
            "failed_stage": r["failed_stage"]}


def run_benchmark(layouts: int, out: Path, tasks=None, scenarios=("sim", "com"), shard: tuple[int, int] = (0, 1),
                  progress=None) -> list[dict]:
    """Run (or read from the cache) every (task, scenario, layout); with ``shard = (i, n)`` run only the
    i-th of every n uncached runs (parallel processes share ``out``), and return the cached rows of all.
    ``progress(done, total)``, if given, is called after each trial (run, cached or another shard's)."""
    from tbbf_planner.data.tasks import NOVEL_TASKS

    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    rows = []
    job = -1
    n_jobs = len(tasks or NOVEL_TASKS) * len(scenarios) * layouts
    for task in tasks or NOVEL_TASKS:
        for scenario in scenarios:
            for k in range(layouts):
                cache = runs / f"{task}_{scenario}_{k:03d}.json"
                job += 1
                if progress is not None and job:
                    progress(job, n_jobs)
                if cache.exists():
                    rows.append(json.loads(cache.read_text()))
                    continue
                if job % shard[1] != shard[0]:
                    continue
                try:
                    row = run_one(task, scenario, k, out / "work" / f"{task}_{scenario}_{k:03d}")
                except Exception as exc:  # noqa: BLE001 - one crashed run is a result, not the end of the benchmark
                    row = {"task": task, "scenario": scenario, "layout": k, "success": False, "transfer": "error",
                           "timing": "skipped", "simulation": "skipped", "plan_s": float("nan"),
                           "retime_s": float("nan"), "sim_wall_s": float("nan"), "wall_s": float("nan"),
                           "duration_s": float("nan"), "demo_duration_s": float("nan"),
                           "failed_criteria": "", "failed_stage": f"error: {type(exc).__name__}: {exc}"}
                from tbbf_planner.io import atomic_write_bytes

                atomic_write_bytes(cache, json.dumps(row).encode())
                rows.append(row)
    if progress is not None:
        progress(n_jobs, n_jobs)
    return rows


def _table(rows: list[dict]) -> list[dict]:
    import numpy as np

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["scenario"]), []).append(r)
    out = []
    for (task, scenario), rs in sorted(groups.items()):
        ok = [r for r in rs if r["success"]]
        planned = [r for r in rs if r["transfer"] == "solved"]
        med = lambda k, xs: float(np.nanmedian([x[k] for x in xs])) if xs else float("nan")  # noqa: E731
        # runs cached before sim_cpu_s was recorded have none
        cpu = [r["duration_s"] / r["sim_cpu_s"] for r in planned if np.isfinite(r.get("sim_cpu_s", np.nan))]
        out.append({"task": task, "scenario": scenario, "runs": len(rs), "success": len(ok),
                    "success_rate_%": 100.0 * len(ok) / len(rs), "transfer_solved": len(planned),
                    "median_plan_s": med("plan_s", planned), "median_retime_s": med("retime_s", planned),
                    "median_duration_ratio": float(np.nanmedian([r["duration_s"] / r["demo_duration_s"]
                                                                 for r in planned])) if planned else float("nan"),
                    "median_sim_speed_x": float(np.nanmedian([r["duration_s"] / r["sim_wall_s"] for r in planned
                                                              if r["sim_wall_s"] == r["sim_wall_s"]]))
                    if planned else float("nan"),
                    "median_sim_speed_cpu_x": float(np.nanmedian(cpu)) if cpu else float("nan"),
                    "fail_transfer": sum(r["failed_stage"] == "transfer" for r in rs),
                    # failed transfers whose layout blocks the demonstrated grasp (runs cached before
                    # this was recorded count as not blocked)
                    "blocked_layouts": sum(bool(r.get("blocked_by")) for r in rs),
                    "fail_sim": sum(r["failed_stage"] == "simulation" for r in rs)})
    return out


def main(argv=None) -> int:
    if argv is None:  # started as a program: glibc's tcache sized for Drake's simulation (see _runtime)
        from tbbf_planner._runtime import tune_allocator

        tune_allocator()
    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.evaluation.benchmark")
    ap.add_argument("--layouts", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("out/bench_success"))
    ap.add_argument("--tasks", default=None, help="comma-separated (default: the five novel tasks)")
    ap.add_argument("--shard", default="0/1", help="i/n: run every n-th uncached run starting at i (run n "
                    "processes on one --out in parallel; the table counts every cached run)")
    args = ap.parse_args(argv)
    tasks = args.tasks.split(",") if args.tasks else None
    try:
        i, n = (int(x) for x in args.shard.split("/"))
        assert 0 <= i < n
    except (ValueError, AssertionError):
        ap.error(f"--shard {args.shard!r}: expected i/n with 0 <= i < n")
    from tbbf_planner.progress import bars_wanted, progress_bar

    with progress_bar("benchmark trials", unit="trials", enabled=bars_wanted()) as progress:
        rows = run_benchmark(args.layouts, args.out, tasks, shard=(i, n), progress=progress)
    table = _table(rows)
    cols = list(table[0]) if table else []
    with open(args.out / "benchmark.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(table)
    total = sum(r["success"] for r in rows)
    blocked = sum(bool(r.get("blocked_by")) for r in rows)
    lines = [f"# Planner success on random new layouts ({args.layouts} per task and scenario)", "",
             f"Machine: {describe_machine()}. Overall: {total}/{len(rows)} successful; {blocked} layouts block "
             f"a demonstrated grasp whichever way round (the hand at its keyframes short of its clearance from "
             f"another object), "
             f"{total}/{len(rows) - blocked} of the others successful.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table:
        lines.append("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values()) + " |")
    (args.out / "benchmark.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
