"""A/B benchmark of the CasADi back-end's two NLP solvers on the same problems, in one run: IPOPT/MUMPS on
the lifted NLP (the default) and Fatrop on the NLP written in stages
(:mod:`tbbf_planner.transfer.fatrop_backend`, option ``solver: fatrop``).

``python -m tbbf_planner.transfer.fatrop_bench [--suite] [--seeds 101 102 ...] [--time-limit S]
[--time-clock work|cpu|wall] [--fatrop-expand yes|no] [--out DIR]`` solves each problem with :func:`tbbf_planner.transfer.solve`
once per solver, one after the other in the same process, and prints one line per (problem, solver):
status, the CPU seconds of the ``solve`` call, the iterations and the raw status of the last solver run,
its cost, the largest violation left in the constraint report (in the unit of its family, which is
named) and whether the two solvers' verdicts (statuses) agree. Problems: ``--suite``, the ten
novel-task problems of ``problems/novel`` (five tasks, sim and com); ``--seeds``, fresh problems
(:func:`tbbf_planner.transfer.fresh_bench.fresh_problem`, seeds used in turn over task and scenario).
``--time-clock`` says what the budget counts (solve's ``time_clock``: deterministic
work-seconds by default). Writes ``fatrop_bench.csv`` and ``fatrop_bench.md`` (machine and budget clock
noted).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from tbbf_planner.transfer.budget import BUDGET_CLOCKS

__all__ = ["SOLVERS", "main", "run_one"]

#: the solvers compared, in the order each problem is solved with them
SOLVERS = ("ipopt", "fatrop")
_PROBLEMS = Path(__file__).resolve().parents[2] / "problems" / "novel"
_FIELDS = ("problem", "solver", "status", "cpu_s", "iterations", "raw_status", "cost", "max_violation",
           "worst_family", "knots", "same_verdict")


def run_one(name: str, problem, solver: str, opts: dict) -> dict:
    """One solve of ``problem`` with ``solver`` (``opts``: ``"all"`` -> the options of every solve, a
    solver's name -> its own): the row of the table (``same_verdict`` filled later)."""
    from tbbf_planner.transfer.solve import solve

    c0 = time.process_time()
    r = solve(problem, solver=solver, **(opts.get(solver) or {}), **opts.get("all", {}))
    cpu = time.process_time() - c0
    worst, fam = 0.0, "-"
    if r.report is not None:
        for e in r.report.entries:
            if e.worst_violation > worst:
                worst, fam = float(e.worst_violation), e.family
    return {"problem": name, "solver": solver, "status": r.status.value, "cpu_s": cpu,
            "iterations": r.stats.get("iterations"), "raw_status": r.stats.get("raw_status", "-"),
            "cost": float(r.stats.get("cost", float("nan"))), "max_violation": worst, "worst_family": fam,
            "knots": r.stats.get("knots"), "same_verdict": ""}


def _problems(a) -> list[tuple[str, object]]:
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.transfer.fresh_bench import fresh_problem
    from tbbf_planner.transfer.problem import load_problem

    out = []
    if a.suite:
        out += [(p.stem, load_problem(p)) for p in sorted(_PROBLEMS.glob("*.yaml"))]
    i = 0
    for seed in a.seeds or ():
        task, sc = NOVEL_TASKS[(i // 2) % len(NOVEL_TASKS)], ("sim", "com")[i % 2]
        i += 1
        out.append((f"fresh_{task}_{sc}_{seed}", fresh_problem(task, sc, seed, a.duration)))
    return out


def _markdown(rows: list[dict], machine: str, fatrop_opts: dict) -> list[str]:
    md = [f"# IPOPT vs Fatrop on the transfer NLP\n\nMachine: {machine}\n\nFatrop options: {fatrop_opts}\n",
          "| problem | solver | status | CPU s | iterations | raw status | cost | max violation (family) | "
          "knots | same verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['problem']} | {r['solver']} | {r['status']} | {r['cpu_s']:.2f} | {r['iterations']} | "
                  f"{r['raw_status']} | {r['cost']:.4g} | {r['max_violation']:.2e} ({r['worst_family']}) | "
                  f"{r['knots']} | {r['same_verdict']} |")
    md.append("")
    for s in SOLVERS:
        v = np.array([r["cpu_s"] for r in rows if r["solver"] == s], float)
        if v.size:
            md.append(f"{s}: CPU s median {np.median(v):.2f}, p95 {np.percentile(v, 95):.2f}, max {v.max():.2f}, "
                      f"total {v.sum():.1f}; solved {sum(r['status'] == 'solved' for r in rows if r['solver'] == s)}"
                      f"/{v.size}")
    agree = [r["same_verdict"] for r in rows if r["solver"] == SOLVERS[-1]]
    md.append(f"same verdicts: {agree.count('yes')}/{len(agree)}")
    return md


def main(argv=None) -> int:
    from tbbf_planner.machine import describe_machine

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.transfer.fatrop_bench")
    ap.add_argument("--suite", action="store_true", help="the problems of problems/novel")
    ap.add_argument("--seeds", type=int, nargs="*", default=[], help="fresh problems of these seeds")
    ap.add_argument("--duration", type=float, default=60.0, help="fresh demonstrations' length, s")
    ap.add_argument("--time-limit", type=float, default=None, help="the transfer's budget, s (default: solve's)")
    ap.add_argument("--time-clock", choices=BUDGET_CLOCKS, default=None,
                    help="what --time-limit counts: deterministic work-seconds ('work', solve's default) or this "
                         "process's CPU time ('cpu') or the wall-clock time ('wall'), which depend on the load")
    ap.add_argument("--fatrop-expand", choices=("yes", "no"), default="no",
                    help="Fatrop's staged NLP expanded to SX (the back-end's option expand; default no)")
    ap.add_argument("--out", type=Path, default=Path("out/fatrop_bench"))
    a = ap.parse_args(argv)
    if not a.suite and not a.seeds:
        ap.error("give --suite and/or --seeds")
    opts = {"all": {} if a.time_limit is None else {"time_limit": a.time_limit},
            "fatrop": {"expand": a.fatrop_expand == "yes"}}
    if a.time_clock is not None:
        opts["all"]["time_clock"] = a.time_clock
    rows: list[dict] = []
    for name, prob in _problems(a):
        pair = [run_one(name, prob, s, opts) for s in SOLVERS]
        same = "yes" if len({r["status"] for r in pair}) == 1 else "no"
        for r in pair:
            r["same_verdict"] = same
            rows.append(r)
            print(f"{name:<34} {r['solver']:<6} {r['status']:<16} cpu {r['cpu_s']:6.2f} s  it {r['iterations']}  "
                  f"{r['raw_status']:<24} cost {r['cost']:.4g}  viol {r['max_violation']:.1e} ({r['worst_family']})"
                  f"  same {same}", flush=True)
    machine = describe_machine()
    a.out.mkdir(parents=True, exist_ok=True)
    with (a.out / "fatrop_bench.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(_FIELDS) + ["machine"])
        w.writeheader()
        for r in rows:
            w.writerow({**{k: r[k] for k in _FIELDS}, "machine": machine})
    md = _markdown(rows, f"{machine}; budget clock {a.time_clock or 'work'}", opts["fatrop"])
    (a.out / "fatrop_bench.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[-(len(SOLVERS) + 1):]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
