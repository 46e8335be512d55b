"""The ``tbbf`` command line. Thin: it parses arguments into library calls and owns the console.

Heavy modules (pydrake, pinocchio, torch) are imported inside the commands, so ``tbbf --help``
answers at once.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

from tbbf_planner.argtypes import non_negative_int, positive_float, positive_int
from tbbf_planner.errors import TbbfError, ValidationError


def _console():
    from rich.console import Console

    return Console(stderr=False)


def _resolve_tasks(arg: str) -> list[str]:
    from tbbf_planner.data.tasks import NOVEL_TASKS, TASKS, TRAINING_TASKS, get_task

    if arg == "all":
        return list(TASKS)
    if arg == "training":
        return list(TRAINING_TASKS)
    if arg == "novel":
        return list(NOVEL_TASKS)
    names = [a.strip() for a in arg.split(",") if a.strip()]
    for nm in names:
        get_task(nm)
    return names


# ----------------------------------------------------------------------------- commands
def cmd_data_generate(args) -> int:
    from rich.progress import BarColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    from tbbf_planner.data.generator import GeneratorConfig, generate_dataset

    tasks = _resolve_tasks(args.task)
    cfg = GeneratorConfig(render_image=not args.no_image,
                          payload_mass_range=tuple(args.payload_mass_range) if args.payload_mass_range else None)
    console = _console()
    total = len(tasks) * args.n
    t0 = time.perf_counter()
    with Progress("[progress.description]{task.description}", BarColumn(), "{task.completed}/{task.total}",
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console) as prog:
        bar = prog.add_task(f"generating {total} demonstrations", total=total)
        paths = generate_dataset(tasks, args.scenario, args.n, args.seed, args.out, workers=args.workers,
                                 config=cfg, overwrite=args.overwrite,
                                 progress=lambda done, _n: prog.update(bar, completed=done))
    dt = time.perf_counter() - t0
    console.print(f"{len(paths)} demonstrations in [bold]{args.out}[/] ({dt:.1f} s, {dt / max(len(paths), 1):.2f} s each)")
    return 0


def cmd_plot_demo(args) -> int:
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.plotting import plot_demonstration

    demo = Demonstration.load(args.file)
    out = plot_demonstration(demo, args.output)
    _console().print(f"wrote {out}")
    return 0


def cmd_inspect(args) -> int:
    from rich.table import Table

    from tbbf_planner.demo import Demonstration
    from tbbf_planner.trajectory import npz_kind

    path = Path(args.artefact)
    if path.is_dir():  # a transfer result folder (tbbf solve ... -o OUT/)
        from tbbf_planner.run_folder import read_status
        from tbbf_planner.transfer.report import print_report

        console = _console()
        run = read_status(path)
        if run is not None:
            console.print(f"run: [bold]{run.get('status', '?')}[/] ({run.get('command', '?')})"
                          + (f": {run['error']}" if run.get("error") else ""))
        if (path / "result.json").is_file():
            print_report(path, console)
        elif run is None:
            raise ValidationError("not a result folder (no manifest.json, no result.json)", file=path,
                                  expected="a folder written by tbbf solve")
        return 0
    console = _console()
    kind = npz_kind(path)
    if kind in ("joint_path", "timed_trajectory"):
        from tbbf_planner.trajectory import JointPath, TimedTrajectory

        art = (JointPath if kind == "joint_path" else TimedTrajectory).load(path)
        n = art.n_knots if kind == "joint_path" else art.t.size
        extra = "" if kind == "joint_path" else f", duration {art.duration:.2f} s"
        console.print(f"[bold]{path}[/]: {kind.replace('_', ' ')}, {n} {'knots' if kind == 'joint_path' else 'samples'}{extra}")
        table = Table(title="segments")
        for col in ("#", "therblig", "range", "object"):
            table.add_column(col)
        for i, s in enumerate(art.segments):
            table.add_row(str(i), f"{s.therblig.code} {s.therblig.title}", f"[{s.start}, {s.stop})", s.obj or "")
        console.print(table)
        for e in art.events:
            console.print(f"gripper {e.action} on {e.obj} at {e.at:g}")
        return 0
    demo = Demonstration.load(path)
    m = demo.meta
    console.print(f"[bold]{args.artefact}[/]: demonstration of [bold]{m.get('task', '?')}[/] "
                  f"({m.get('scenario', '?')}), {demo.n_frames} frames over {demo.duration:.1f} s, "
                  f"image {'x'.join(map(str, demo.image.shape)) if demo.image is not None else 'none'}")
    if demo.scene is not None:
        objs = demo.scene.get("objects", [])
        console.print(f"scene: {len(objs)} objects: " + ", ".join(o.get("spec", o).get("name", "?") for o in objs))
    if demo.labels is not None:
        table = Table(title="therblig segments")
        for col in ("#", "therblig", "frames", "start [s]", "duration [s]", "object"):
            table.add_column(col)
        for i, s in enumerate(demo.segments):
            table.add_row(str(i), f"{s.therblig.code} {s.therblig.title}", f"[{s.start}, {s.stop})",
                          f"{demo.t[s.start]:.1f}", f"{s.length * demo.dt:.1f}", s.obj or "")
        console.print(table)
    return 0


def cmd_tasks(args) -> int:
    from rich.table import Table

    from tbbf_planner.data.tasks import TASKS

    table = Table(title="tasks")
    for col in ("name", "kind", "objects", "steps", "script"):
        table.add_column(col)
    for t in TASKS.values():
        table.add_row(t.name, "novel" if t.novel else "training", ", ".join(t.object_names), str(len(t.steps)),
                      " ".join(s.therblig.code for s in t.steps))
    _console().print(table)
    return 0


def cmd_quickstart(args) -> int:
    """The README's main job for now: generate and plot one demonstration of each given task."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.plotting import plot_demonstration

    console = _console()
    out = Path(args.out)
    for task in _resolve_tasks(args.task):
        t0 = time.perf_counter()
        demo = generate_demonstration(task, args.scenario, args.seed)
        npz = demo.save(out / f"{task}_{args.scenario}.npz", overwrite=True)
        png = plot_demonstration(demo, out / f"{task}_{args.scenario}.png")
        console.print(f"{task}: {len(demo.segments)} segments, {time.perf_counter() - t0:.1f} s -> {npz}, {png}")
    return 0


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from tbbf_planner import __version__

    p = argparse.ArgumentParser(prog="tbbf", description="Therblig-based trajectory transfer planner.",
                                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")
    p.add_argument("--version", action="version", version=f"tbbf {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="synthetic expert demonstrations").add_subparsers(dest="data_cmd", required=True)
    g = data.add_parser("generate", help="generate demonstrations of tasks")
    g.add_argument("--task", default="training", help="task name(s, comma-separated), 'training', 'novel' or 'all'")
    g.add_argument("--scenario", choices=("sim", "com"), default="sim")
    g.add_argument("--n", type=positive_int, default=1, help="demonstrations per task")
    g.add_argument("--seed", type=non_negative_int, default=0)
    g.add_argument("--out", required=True, help="output folder (existing files are kept: resumable)")
    g.add_argument("--workers", type=positive_int, default=None, help="processes (default: all cores)")
    g.add_argument("--overwrite", action="store_true", help="regenerate files that already exist")
    g.add_argument("--no-image", action="store_true", help="skip rendering the scene image")
    g.add_argument("--payload-mass-range", type=positive_float, nargs=2, metavar=("LO", "HI"), default=None,
                   help="draw each grasped object's mass log-uniformly in [LO, HI] kg per demonstration "
                        "(the segmentation training set: 0.02 1.5); default: the task library's masses")
    g.set_defaults(func=cmd_data_generate)

    plot = sub.add_parser("plot", help="PNG plots").add_subparsers(dest="plot_cmd", required=True)
    pd = plot.add_parser("demo", help="plot a demonstration")
    pd.add_argument("file")
    pd.add_argument("-o", "--output", required=True)
    pd.set_defaults(func=cmd_plot_demo)

    ins = sub.add_parser("inspect", help="summarise an artefact (a demonstration .npz/.csv)")
    ins.add_argument("artefact")
    ins.set_defaults(func=cmd_inspect)

    tk = sub.add_parser("tasks", help="list the task library")
    tk.set_defaults(func=cmd_tasks)

    qs = sub.add_parser("quickstart", help="generate and plot a demonstration of the default task")
    qs.add_argument("--task", default="paper_stamping")
    qs.add_argument("--scenario", choices=("sim", "com"), default="com")
    qs.add_argument("--seed", type=non_negative_int, default=0)
    qs.add_argument("--out", default="out/quickstart")
    qs.set_defaults(func=cmd_quickstart)

    # Stage modules add their own verbs; each register() must stay light (no heavy imports).
    import importlib

    for module in _STAGE_CLIS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and module.startswith(exc.name):
                continue
            raise
        mod.register(sub)
    return p


#: Modules whose ``register(subparsers)`` adds the stage verbs (segment, solve, retime, simulate, ...).
_STAGE_CLIS = ("tbbf_planner.segmentation.cli", "tbbf_planner.stage_cli", "tbbf_planner.evaluation.cli",
               "tbbf_planner.perception.cli", "tbbf_planner.run_images")


#: exit statuses of every verb (also in ``tbbf --help``)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = f"""exit status:
  {EXIT_OK}    success (the verb did what it was asked; for solve: every success criterion passed)
  {EXIT_FAILED}    the run completed and the task failed (infeasible transfer, failed timing or criterion)
  {EXIT_BAD_INPUT}    bad input (a file, field or argument; the message names it) or an unwritable output
  {EXIT_INTERNAL}    internal error (one line here, the traceback in the log file it names)
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C); a result folder's manifest.json then says "interrupted"
"""


def _crash_log(args, exc: BaseException) -> Path:
    """Write the traceback of an unexpected exception next to the run's output (or to a temporary file)."""
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    out = getattr(args, "output", None) or getattr(args, "out", None)
    for folder in ([Path(out)] if out else []) + [Path(tempfile.gettempdir())]:
        if folder.suffix:  # an output file: its folder
            folder = folder.parent
        try:
            if folder.is_dir():
                f = folder / ("tbbf.log" if folder != Path(tempfile.gettempdir()) else f"tbbf-{os.getpid()}.log")
                f.write_text(text)
                return f
        except OSError:
            continue
    return Path("-")


def _written_file(name) -> str:
    """The file a failed write was for: an atomic write's temporary ``DIR/.NAME.XXXXXXXX`` (see
    :func:`tbbf_planner.io.atomic_write_bytes`) reads as ``DIR/NAME``."""
    import re

    p = Path(os.fsdecode(name))
    m = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]{8}", p.name)
    return str(p.with_name(m.group(1))) if m else str(p)


#: verbs that run the Drake simulation: started as a program, they re-execute once with a tuned allocator
_SIMULATING = ("solve", "simulate")


def main(argv: list[str] | None = None) -> int:
    """Run one ``tbbf`` verb; returns its exit status (:data:`EXIT_CODES`)."""
    parser = build_parser()
    args = parser.parse_args(argv)  # --help, --version and argument errors exit here, before any re-exec
    if argv is None and args.command in _SIMULATING:  # glibc's tcache sized for Drake's simulation (_runtime)
        from tbbf_planner._runtime import tune_allocator

        tune_allocator()
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except TbbfError as exc:
        print(f"tbbf: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("tbbf: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # an unwritable or full output, an unreadable input
        where = f" '{_written_file(exc.filename)}'" if exc.filename else ""
        print(f"tbbf: error: cannot read or write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # noqa: BLE001 - one line, never a traceback on the console
        log_file = _crash_log(args, exc)
        print(f"tbbf: internal error in '{args.command}': {type(exc).__name__}: {exc} (traceback in {log_file})",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
