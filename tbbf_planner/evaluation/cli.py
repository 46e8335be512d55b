"""The ``tbbf evaluate`` verb (registered by :mod:`tbbf_planner.cli`): trials on fresh demonstrations.

``tbbf evaluate --tasks novel --scenarios sim com --seeds 0:10 --segments oracle --layouts geometric -o OUT``
runs every (task, scenario, seed) through :mod:`tbbf_planner.evaluation.harness` and writes
``OUT/trials.csv`` and ``OUT/summary.md`` (:mod:`tbbf_planner.evaluation.tables`); ``--workers N`` / ``--ray``
run trials at once (:mod:`tbbf_planner.evaluation.pool`), ``--methods`` runs several methods on the same
trials into ``OUT/<method>/`` and writes Table III (:mod:`tbbf_planner.evaluation.table3`), ``--segmenter``
picks the segmenter of ``--segments predict`` (``mgsf``, ``bert`` or a checkpoint), ``--attribute``
writes the failures by module (:mod:`tbbf_planner.evaluation.attribution`). Nothing heavy is imported until
the verb runs.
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


def _methods(arg: str | None) -> list[str] | None:
    """The methods of ``--methods a,b`` (validated), or None without the option."""
    if arg is None:
        return None
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.evaluation.harness import _check_method

    names: list[str] = []
    for m in (x.strip() for x in arg.split(",")):
        if m and m not in names:
            _check_method(m)
            names.append(m)
    if not names:
        raise ValidationError(f"--methods {arg!r}", field="--methods", expected="one method name or more")
    return names


def _with_bar(console, label: str, run):
    """``run(progress)`` with a bar (trials done / failed / ETA) on a terminal, one line per trial otherwise."""
    failed = [0]

    def line(done: int, total: int, row: dict | None) -> str:
        if row is None:
            return f"{label}: {total} trials to run"
        if not row["success"] and row["failed_stage"]:
            failed[0] += 1
        return (f"{label} {done}/{total} {row['task']} {row['scenario']} seed {row['seed']}: {row['verdict']}"
                + (f" ({row['failed_stage']}: {row['failure'][:80]})" if row["failed_stage"] else ""))

    if not sys.stdout.isatty():  # a log: one line per trial
        return run(lambda d, n, r: console.print(line(d, n, r), highlight=False))
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("[red]{task.fields[failed]} failed"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=console) as prog:
        bar = prog.add_task(label, total=None, failed=0)

        def progress(done: int, total: int, row: dict | None) -> None:
            what = line(done, total, row)
            prog.update(bar, completed=done, total=total, failed=failed[0], description=what[:70])

        return run(progress)


def cmd_evaluate(args) -> int:
    from rich.console import Console

    from tbbf_planner.evaluation.harness import EvaluationConfig, plan_trials, run_evaluation
    from tbbf_planner.evaluation.tables import write_tables
    from tbbf_planner.machine import describe_machine

    config = EvaluationConfig(segments=args.segments, poses=args.poses, layouts=args.layouts,
                              simulate=not args.no_sim, cap_s=args.cap, cpu_cap_s=args.cpu_cap,
                              max_iter=args.max_iter, bindings=args.bindings, segmenter=args.segmenter,
                              **({"geometry": args.geometry} if args.geometry else {}),
                              **({"renderer": args.renderer} if args.renderer else {}))
    methods = _methods(args.methods)
    trials = plan_trials(_tasks(args.tasks), args.scenarios, parse_seeds(args.seeds, args.trials))
    out = Path(args.output)
    console = Console()
    machine = describe_machine()
    pool = {"workers": args.workers, "ray": args.ray}
    results: dict[str, list[dict]] = {}
    for method in methods or [config.method]:
        cfg = config.replace(method=method, **_method_modes(method))
        mout = out / method if methods else out
        rows = _with_bar(console, method, lambda p, c=cfg, o=mout: run_evaluation(trials, c, o, shard=args.shard,
                                                                                 progress=p, **pool))
        csv_path, md_path = write_tables(rows, mout, planned=len(trials), config=cfg.to_dict(), machine=machine)
        console.print(md_path.read_text(), markup=False, highlight=False, soft_wrap=True)
        console.print(f"{method}: {len(rows)} of {len(trials)} trials done; wrote {csv_path} and {md_path}")
        if args.attribute:
            _attribute(console, trials, cfg, mout, rows, pool, machine)
        results[method] = rows
    if methods:
        from tbbf_planner.evaluation.table3 import write_table3

        paths = write_table3(results, out, planned=len(trials), machine=machine, modes=_modes(config)
                             + ("; bert: segments predicted by its own segmenter" if "bert" in methods else ""))
        console.print(paths[0].read_text(), markup=False, highlight=False, soft_wrap=True)
        console.print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _method_modes(method: str) -> dict[str, str]:
    """What a method fixes whatever the options say: ``bert`` plans on its own segmenter's predictions."""
    return {"segments": "predict", "segmenter": "bert"} if method == "bert" else {}


def _modes(cfg) -> str:
    seg = f" ({cfg.segmenter})" if cfg.segments == "predict" else ""
    return (f"segments {cfg.segments}{seg}, poses {cfg.poses}, layouts {cfg.layouts}"
            + ("" if cfg.simulate else ", not simulated"))


def _attribute(console, trials, cfg, out: Path, rows, pool, machine: str) -> None:
    from tbbf_planner.evaluation.attribution import attribute_failures, write_failures

    def run(p):
        return attribute_failures(trials, cfg, out, rows, progress=lambda m, d, n, r: p(d, n, r), **pool)

    failures = _with_bar(console, f"{cfg.method} attribution", run)
    paths = write_failures(failures, rows, out, machine=machine, modes=f"{cfg.method}: {_modes(cfg)}")
    console.print(paths[2].read_text(), markup=False, highlight=False, soft_wrap=True)
    console.print("wrote " + ", ".join(str(p) for p in paths))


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
                    help="ground-truth labels or predicted by --segmenter (the method bert always predicts)")
    ev.add_argument("--segmenter", default="mgsf", metavar="PATH|mgsf|bert",
                    help="the segmenter of --segments predict: mgsf (the shipped MGSF, default), bert (the "
                         "BERT-like Transformer encoder trained here) or a checkpoint's path")
    ev.add_argument("--poses", choices=("oracle", "registered"), default="oracle",
                    help="the new layout's true poses, or 'registered': found in its rendered image (plan on the "
                         "perceived scene, judge in the true one)")
    ev.add_argument("--geometry", choices=("perceived", "recorded"), default=None,
                    help="with --poses registered: the task objects' shapes and demonstration poses fitted from "
                         "the images (perceived) or read from the demonstration's scene record (recorded); "
                         "default: the perception stage's")
    ev.add_argument("--renderer", choices=("raycast", "drake"), default=None,
                    help="who renders the demonstration's and the new scene's images: Drake's RenderEngineVtk with "
                         "the arm in view (the default) or the project's ray caster (the second renderer)")
    ev.add_argument("--layouts", choices=("planner", "geometric"), default="geometric",
                    help="layouts the planner's reachability check accepts, or the arm's reach and non-overlap alone")
    ev.add_argument("--bindings", choices=("rule", "oracle"), default="rule",
                    help="predicted segments bound to objects by the binding rule, or to the true objects")
    ev.add_argument("--no-sim", action="store_true", help="plan and retime only (no verdict of success)")
    ev.add_argument("--cpu-cap", type=positive_float, default=900.0,
                    help="CPU-time cap per trial, s (900): a trial's process is stopped past it")
    ev.add_argument("--cap", type=positive_float, default=3600.0, help="wall-clock cap per trial, s (3600)")
    ev.add_argument("--max-iter", type=positive_int, default=None, help="the transfer solver's iteration limit")
    ev.add_argument("--workers", type=positive_int, default=1,
                    help="trials at once on this machine (each in its own capped process; default 1)")
    ev.add_argument("--ray", nargs="?", const=True, default=False, metavar="ADDRESS",
                    help="run the trials as Ray tasks: on a local Ray instance, or on the cluster at ADDRESS "
                         "(needs the 'ray' extra)")
    ev.add_argument("--methods", default=None,
                    help="methods run on the same trials, comma-separated (tbbf and the baselines): "
                         "OUT/<method>/ each, and OUT/table3.md/.csv/.png comparing them")
    ev.add_argument("--attribute", action="store_true",
                    help="re-run each failed trial with each predicted module replaced by ground truth and "
                         "write OUT/failures.md/.csv (the failures by module)")
    ev.add_argument("--shard", type=_shard, default=(0, 1),
                    help="i/n: run the i-th of every n uncached trials (n processes on one -o)")
    ev.add_argument("-o", "--output", required=True, help="output folder")
    ev.set_defaults(func=cmd_evaluate)
