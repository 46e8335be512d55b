"""The ``tbbf evaluate`` verb (registered by :mod:`tbbf_planner.cli`): trials on fresh demonstrations.

``tbbf evaluate --tasks novel --scenarios sim com --seeds 0:10 --segments oracle --layouts geometric -o OUT``
runs every (task, scenario, seed) through :mod:`tbbf_planner.evaluation.harness` and writes
``OUT/trials.csv`` and ``OUT/summary.md`` (:mod:`tbbf_planner.evaluation.tables`). Nothing heavy is
imported until the verb runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tbbf_planner.argtypes import positive_float, positive_int

__all__ = ["register", "parse_seeds"]


def parse_seeds(text: str | None, trials: int | None) -> list[int]:
    """The trial seeds of ``--seeds A:B`` (A <= seed < B) or ``--seeds A`` (from A) and ``--trials N``.

    Without ``--seeds`` the seeds start at 0; without ``--trials`` a range gives its own length and a
    start gives 10 trials. A range and a different ``--trials`` contradict each other (an error)."""
    from tbbf_planner.errors import ValidationError

    start, stop = 0, None
    if text is not None:
        parts = text.split(":")
        try:
            if len(parts) > 2:
                raise ValueError
            start = int(parts[0])
            stop = int(parts[1]) if len(parts) == 2 else None
        except ValueError:
            raise ValidationError(f"--seeds {text!r}", field="--seeds", expected="A:B (A <= seed < B) or A") from None
        if start < 0 or (stop is not None and stop <= start):
            raise ValidationError(f"--seeds {text!r}", field="--seeds", expected="0 <= A < B")
    if stop is not None and trials is not None and trials != stop - start:
        raise ValidationError(f"--trials {trials} with --seeds {text} ({stop - start} seeds)", field="--trials",
                              expected="as many trials as the seed range holds, or one of the two")
    n = trials if trials is not None else (stop - start if stop is not None else 10)
    return list(range(start, start + n))


def _tasks(arg: str) -> list[str]:
    from tbbf_planner.data.tasks import NOVEL_TASKS, TASKS, TRAINING_TASKS
    from tbbf_planner.errors import ValidationError

    groups = {"novel": list(NOVEL_TASKS), "training": list(TRAINING_TASKS), "all": list(TASKS)}
    names: list[str] = []
    for a in (x.strip() for x in arg.split(",")):
        if not a:
            continue
        if a not in groups and a not in TASKS:
            raise ValidationError(f"unknown task {a!r}", field="--tasks",
                                  expected=f"'novel', 'training', 'all' or task names: {', '.join(TASKS)}")
        names += [t for t in groups.get(a, [a]) if t not in names]
    return names


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected i/n with 0 <= i < n") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"{text!r}: expected i/n with 0 <= i < n")
    return i, n


def cmd_evaluate(args) -> int:
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    from tbbf_planner.evaluation.harness import EvaluationConfig, plan_trials, run_evaluation
    from tbbf_planner.evaluation.tables import write_tables

    config = EvaluationConfig(segments=args.segments, poses=args.poses, layouts=args.layouts,
                              simulate=not args.no_sim, cap_s=args.cap, cpu_cap_s=args.cpu_cap,
                              max_iter=args.max_iter)
    trials = plan_trials(_tasks(args.tasks), args.scenarios, parse_seeds(args.seeds, args.trials))
    out = Path(args.output)
    console = Console()
    failed = [0]

    def line(done: int, total: int, row: dict | None) -> str:
        if row is not None and not row["success"] and row["verdict"] != "planned":
            failed[0] += 1
        if row is None:
            return f"{total} trials to run"
        return (f"{done}/{total} {row['task']} {row['scenario']} seed {row['seed']}: {row['verdict']}"
                + (f" ({row['failed_stage']}: {row['failure'][:80]})" if row["failed_stage"] else ""))

    if not sys.stdout.isatty():  # a log: one line per trial
        rows = run_evaluation(trials, config, out, shard=args.shard,
                              progress=lambda d, n, r: console.print(line(d, n, r), highlight=False))
    else:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("[red]{task.fields[failed]} failed"), TimeElapsedColumn(), TimeRemainingColumn(),
                      console=console) as prog:
            bar = prog.add_task("trials", total=None, failed=0)

            def progress(done: int, total: int, row: dict | None) -> None:
                what = line(done, total, row)
                prog.update(bar, completed=done, total=total, failed=failed[0], description=what[:70])

            rows = run_evaluation(trials, config, out, shard=args.shard, progress=progress)
    csv_path, md_path = write_tables(rows, out, planned=len(trials), config=config.to_dict())
    console.print(md_path.read_text(), markup=False, highlight=False, soft_wrap=True)
    console.print(f"{len(rows)} of {len(trials)} trials done; wrote {csv_path} and {md_path}")
    return 0


def register(sub) -> None:
    """Add ``evaluate`` to the ``tbbf`` sub-commands."""
    ev = sub.add_parser("evaluate", help="trials on fresh demonstrations and layouts: success, failures by stage",
                        description="Each trial (task, scenario, seed) draws its own demonstration, layout and "
                                    "lighting from its seed and runs the whole pipeline in its own process and "
                                    "folder; rows are cached in OUT/trials/ (a rerun resumes).")
    ev.add_argument("--tasks", default="novel", help="task names (comma-separated), 'novel', 'training' or 'all'")
    ev.add_argument("--scenarios", nargs="+", choices=("sim", "com"), default=["sim", "com"])
    ev.add_argument("--trials", type=positive_int, default=None, help="trials per task and scenario")
    ev.add_argument("--seeds", default=None, help="trial seeds A:B (A <= seed < B) or a first seed A (default 0)")
    ev.add_argument("--segments", choices=("oracle", "predict"), default="oracle",
                    help="ground-truth labels or the shipped MGSF")
    ev.add_argument("--poses", choices=("oracle", "registered"), default="oracle",
                    help="the new layout's true poses ('registered' needs the perception stage: refused for now)")
    ev.add_argument("--layouts", choices=("planner", "geometric"), default="geometric",
                    help="layouts the planner's reachability check accepts, or the arm's reach and non-overlap alone")
    ev.add_argument("--no-sim", action="store_true", help="plan and retime only (no verdict of success)")
    ev.add_argument("--cpu-cap", type=positive_float, default=900.0,
                    help="CPU-time cap per trial, s (900): a trial's process is stopped past it")
    ev.add_argument("--cap", type=positive_float, default=3600.0, help="wall-clock cap per trial, s (3600)")
    ev.add_argument("--max-iter", type=positive_int, default=None, help="the transfer solver's iteration limit")
    ev.add_argument("--shard", type=_shard, default=(0, 1),
                    help="i/n: run the i-th of every n uncached trials (n processes on one -o)")
    ev.add_argument("-o", "--output", required=True, help="output folder")
    ev.set_defaults(func=cmd_evaluate)
