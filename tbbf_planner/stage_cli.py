"""The stage verbs of ``tbbf``: ``solve``, ``retime``, ``simulate`` and ``export`` (registered by :mod:`tbbf_planner.cli`).

Each verb is the library call of its stage (:mod:`tbbf_planner.pipeline`) on the previous stage's saved
file; the hand-off record in that file (:mod:`tbbf_planner.handoff`) brings the limits, payloads, clearance
check, scene and success criteria, so ``tbbf retime OUT/joint_path.npz`` then ``tbbf simulate
OUT/trajectory.npz`` reproduce what ``tbbf solve`` wrote. Nothing heavy is imported until a verb runs.
"""

from __future__ import annotations

import json
from pathlib import Path

from tbbf_planner.argtypes import positive_float, positive_int

__all__ = ["TIME_CLOCKS", "register"]

#: what ``--time-limit`` counts (:data:`tbbf_planner.transfer.budget.BUDGET_CLOCKS`, named here so that the
#: parser imports nothing of the transfer)
TIME_CLOCKS = ("work", "cpu", "wall")


# ----------------------------------------------------------------------------- solve
def cmd_solve(args) -> int:
    from rich.console import Console

    from tbbf_planner.pipeline import run_problem
    from tbbf_planner.progress import bars_wanted, progress_bar

    console = Console(quiet=args.quiet or args.json)
    opts = {}
    if args.max_iter is not None:
        opts["max_iter"] = args.max_iter
    if args.time_limit is not None:
        opts["time_limit"] = args.time_limit
    if args.time_clock is not None:
        opts["time_clock"] = args.time_clock
    with progress_bar("simulating", unit="s", console=console, waiting="solving the transfer and retiming ...",
                      enabled=bars_wanted(quiet=args.quiet, json=args.json)) as sim_progress:
        res = run_problem(Path(args.problem), Path(args.output), backend=args.backend, simulate=not args.no_sim,
                          html=args.html, plots=not args.no_plots, diagnose=not args.no_diagnose,
                          sim_progress=sim_progress, **opts)
    summary = res.to_dict()
    if args.json:
        print(json.dumps({**summary, "segments": _segment_lines(Path(args.output))}, indent=1, default=str))
    elif args.full:
        _print_full(console, res, Path(args.output))
    else:
        _print_short(console, res, Path(args.output))
    planned = summary["verdict"] == "planned"
    verdict = ("[bold green]SUCCESS[/]" if res.success else
               "[bold yellow]PLANNED[/] (not simulated: no verdict of success)" if planned else
               "[bold red]NOT SUCCESSFUL[/]")
    line = (f"{verdict}: transfer {summary['transfer']}, timing {summary['timing']}, "
            f"simulation {summary['simulation']}; artefacts in {args.output}")
    if args.quiet and not args.json:
        Console().print(line)
    else:
        console.print(line)
    return 0 if res.success or (args.no_sim and planned) else 1


def _segment_lines(out: Path) -> list[dict]:
    """Per therblig segment of ``OUT/report.json``: its families' count, the violated ones and the
    tightest satisfied row (smallest margin, in its family's unit)."""
    f = out / "report.json"
    if not f.is_file():
        return []
    entries = json.loads(f.read_text())["entries"]
    segs: dict[int, dict] = {}
    for e in entries:
        d = segs.setdefault(e["segment"], {"segment": e["segment"], "therblig": e["therblig"], "object": e["object"],
                                           "families": 0, "violated": [], "tightest": None})
        d["families"] += 1
        if not e["satisfied"]:
            d["violated"].append({"family": e["family"], "worst_violation": e["worst_violation"], "unit": e["unit"],
                                  "frame": e["frame"], "against": e.get("against")})
        elif d["tightest"] is None or e["margin"] < d["tightest"]["margin"]:
            d["tightest"] = {"family": e["family"], "margin": e["margin"], "unit": e["unit"]}
    return [segs[k] for k in sorted(segs)]


def _print_short(console, res, out: Path) -> None:
    """The default console: the transfer's line, one line per therblig segment, the failed rows only."""
    if res.transfer is not None:
        colour = "green" if res.transfer.ok else "red"
        console.print(f"[bold {colour}]{res.transfer.status.value.upper()}[/]  {res.transfer.message}")
    for d in _segment_lines(out):
        head = f"  {d['segment']:>2} {d['therblig']:<2} {d['object'] or '-':<14}"
        if d["violated"]:
            v = max(d["violated"], key=lambda x: x["worst_violation"])
            console.print(f"{head} [red]{len(d['violated'])}/{d['families']} families violated[/], worst "
                          f"{v['family']} by {v['worst_violation']:.3g} {v['unit']} at frame {v['frame']}"
                          + (f" vs {v['against']}" if v.get("against") else ""))
        else:
            t = d["tightest"] or {"family": "-", "margin": float("nan"), "unit": ""}
            console.print(f"{head} [green]{d['families']} families ok[/], tightest {t['family']} "
                          f"(margin {t['margin']:.3g} {t['unit']})")
    if res.timing is not None:
        console.print(f"retiming: [bold]{res.timing_status.value}[/], {res.timing.duration:.2f} s")
    if res.sim is not None:
        failed = res.sim.failed()
        console.print(f"simulation: [bold]{res.sim.status.value}[/], {len(res.sim.criteria) - len(failed)}/"
                      f"{len(res.sim.criteria)} criteria passed")
        for c in failed:
            seg = "" if c.segment is None else f" (segment {c.segment} {c.therblig or ''})"
            console.print(f"  [red]✗[/] {c.name}{seg}: {c.value:.4g} {c.unit}, needs {c.sense} {c.threshold:.4g}")
        for line in res.sim.diagnosis:
            console.print(f"  [red]•[/] {line}")


def _print_full(console, res, out: Path) -> None:
    from tbbf_planner.transfer.report import print_report

    print_report(out, console)
    if res.timing is not None:
        console.print(f"retiming: [bold]{res.timing_status.value}[/], {res.timing.duration:.2f} s "
                      f"(TOPPRA {res.timing.toppra_duration or float('nan'):.2f} s vs Drake Toppra "
                      f"{res.timing.drake_toppra_duration or float('nan'):.2f} s on the transports)")
    if res.sim is not None:
        _print_criteria(console, res.sim)


def _print_criteria(console, report) -> None:
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"simulation: {report.status.value}")
    for col in ("criterion", "value", "threshold", "segment", "passed"):
        table.add_column(col)
    for c in report.criteria:
        table.add_row(escape(c.name), f"{c.value:.4g} {c.unit}", f"{c.sense} {c.threshold:.4g}",
                      "" if c.segment is None else f"{c.segment} {c.therblig or ''}",
                      "[green]yes[/]" if c.passed else "[red]NO[/]")
    console.print(table)
    for line in report.diagnosis:
        console.print(f"[red]•[/] {escape(line)}")


# ----------------------------------------------------------------------------- retime
def _load_joint_path(src: Path, stride: int):
    """A JointPath file, or a demonstration's own joint path (every ``stride``-th frame)."""
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.trajectory import JointPath, npz_kind

    kind = npz_kind(src)
    if kind not in (None, "joint_path"):
        raise ValidationError(f"this is a {kind.replace('_', ' ')} file", file=src, field="kind",
                              expected="a joint path .npz (tbbf solve output) or a demonstration .npz")
    if kind == "joint_path" or src.suffix.lower() != ".npz":
        return JointPath.load(src), False
    return JointPath.from_demonstration(Demonstration.load(src), stride=stride), True


def cmd_retime(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from tbbf_planner.errors import ValidationError
    from tbbf_planner.io import write_json
    from tbbf_planner.pipeline import retime_stage
    from tbbf_planner.timing import TimingConfig, retime

    src = Path(args.path)
    path, from_demo = _load_joint_path(src, args.stride)
    config = TimingConfig(use_speed_scale=args.use_speed_scale)
    console = Console()
    if from_demo or "handoff" not in path.meta:
        console.print("[yellow]note[/]: no hand-off record in the input (not a tbbf solve output): retimed under "
                      "the datasheet limits, without payloads or a clearance check")
        res = retime(path, config=config)
    else:
        status = path.meta.get("transfer_status", "solved")
        if status != "solved" and not args.force:
            raise ValidationError(f"the joint path is the last iterate of a failed transfer ({status})", file=src,
                                  field="meta.transfer_status", expected="a solved transfer (or --force)")
        res = retime_stage(path, config=config)
    out = Path(args.output)
    if res.trajectory is not None and (res.status.value != "failed" or args.force):
        res.trajectory.save(out, overwrite=args.overwrite)
    write_json(out.with_suffix(".timing.json"), res.to_dict(), indent=2)
    table = Table(title=f"retiming: {res.status.value}, {res.duration:.2f} s")
    for col in ("segment", "therblig", "method", "duration [s]", "slow-down", "Drake Toppra [s]", "note"):
        table.add_column(col)
    for p in res.pieces:
        table.add_row(str(p["segment"]), p["therblig"], p["method"], f"{p['duration_s']:.2f}", f"{p['slowdown']:.3f}",
                      "" if p["drake_toppra_s"] is None else f"{p['drake_toppra_s']:.2f}", p["note"])
    console.print(table)
    worst: dict[str, float] = {}
    for v in res.verification:
        worst[v["family"]] = max(worst.get(v["family"], 0.0), v["max_ratio"])
    console.print("worst limit use at 1 kHz: " + ", ".join(f"{k} {100 * x:.1f} %" for k, x in worst.items()))
    if args.plot and res.trajectory is not None:
        from tbbf_planner.handoff import Handoff
        from tbbf_planner.robot import PandaKinematics
        from tbbf_planner.timing.plots import plot_timed_trajectory

        limits = Handoff.of(path).panda_limits() if "handoff" in path.meta else None
        kin = PandaKinematics(limits=limits)
        plot_timed_trajectory(res.trajectory, args.plot, limits=kin.limits, kin=kin)
        console.print(f"wrote {args.plot}")
    if res.message:
        console.print(res.message)
    return 0 if res.status.value != "failed" else 1


# ----------------------------------------------------------------------------- simulate
def cmd_simulate(args) -> int:
    from rich.console import Console

    from tbbf_planner.errors import ValidationError
    from tbbf_planner.pipeline import simulate_stage
    from tbbf_planner.progress import bars_wanted, progress_bar
    from tbbf_planner.scene import Scene
    from tbbf_planner.sim.criteria import SuccessCriteria
    from tbbf_planner.sim.report import SimStatus
    from tbbf_planner.sim.simulate import SimConfig, simulate
    from tbbf_planner.trajectory import TimedTrajectory

    console = Console()
    traj = TimedTrajectory.load(args.trajectory)
    scene = Scene.load(args.scene) if args.scene else None
    criteria = SuccessCriteria.load(args.criteria) if args.criteria else None
    cfg = SimConfig() if args.time_step is None else SimConfig(time_step=args.time_step)
    if "handoff" not in traj.meta and scene is None:
        raise ValidationError("the trajectory carries no scene (not a tbbf retime output of a solve)",
                              file=args.trajectory, field="SCENE", expected="a scene .json argument")
    with progress_bar("simulating", unit="s", console=console, waiting="building the simulation ...",
                      enabled=bars_wanted()) as progress:
        if "handoff" in traj.meta:
            report, criteria = simulate_stage(traj, scene=scene, criteria=criteria, config=cfg, html=args.html,
                                              progress=progress)
        else:
            report = simulate(scene, traj, criteria=criteria, config=cfg, html=args.html, progress=progress)
    _print_criteria(console, report)
    m = report.metrics
    if "real_time_factor" in m:
        console.print(f"{m['sim_time']:.1f} s simulated in {m['wall_time']:.1f} s "
                      f"({m['real_time_factor']:.1f}x real time, step {m['time_step'] * 1e3:g} ms)")
    if args.output:
        console.print(f"report: {report.save(args.output)}")
    if args.html and report.html:
        console.print(f"replay: {report.html}")
    if args.plot and report.log is not None:
        from tbbf_planner.sim.plots import plot_sim

        console.print(f"plot: {plot_sim(report, Path(args.plot), criteria=criteria)}")
    return {SimStatus.SUCCESS: 0, SimStatus.FAILED: 1, SimStatus.SIM_ERROR: 3}[report.status]


# ----------------------------------------------------------------------------- export
def cmd_export(args) -> int:
    from rich.console import Console

    from tbbf_planner.errors import TbbfError
    from tbbf_planner.export import export_trajectory
    from tbbf_planner.trajectory import TimedTrajectory

    src = Path(args.source)
    traj_file = src / "trajectory.npz" if src.is_dir() else src
    traj = TimedTrajectory.load(traj_file)
    out = Path(args.output) if args.output else traj_file.with_name(f"trajectory_{args.rate:g}hz.{args.format}")
    try:
        written = export_trajectory(traj, out, fmt=args.format, rate_hz=args.rate, overwrite=args.overwrite)
    except TbbfError as e:  # name the trajectory the error is about
        if e.file is not None:
            raise
        raise type(e)(e.message, file=traj_file, field=e.field, frame=e.frame, therblig=e.therblig,
                      expected=e.expected) from None
    Console().print(f"wrote {written} ({args.format}, {args.rate:g} Hz, {traj.duration:.2f} s, within the "
                    f"limits it was planned under)")
    return 0


# ----------------------------------------------------------------------------- parser
def register(sub) -> None:
    """Add ``solve``, ``retime`` and ``simulate`` to the ``tbbf`` sub-commands (light: no heavy imports)."""
    p = sub.add_parser("solve", help="transfer a demonstration to a new layout, retime and simulate it",
                       description="Transfer, retime and simulate a problem file; every stage's output is kept "
                                   "in the result folder.")
    p.add_argument("problem", metavar="PROBLEM.yaml")
    p.add_argument("-o", "--output", required=True, metavar="OUT/",
                   help="result folder (joint_path.npz, report.json, trajectory.npz, sim_report.json, plots)")
    p.add_argument("--backend", choices=("casadi", "drake"), default=None, help="default: the problem's")
    p.add_argument("--max-iter", type=positive_int, default=None, help="solver iteration limit")
    p.add_argument("--time-limit", type=positive_float, default=None, metavar="S",
                   help="budget of the transfer, s (work-seconds unless --time-clock names a clock; default: "
                        "the problem's backend.options.time_limit, else 30)")
    p.add_argument("--time-clock", choices=TIME_CLOCKS, default=None,
                   help="what --time-limit counts: 'work', deterministic work-seconds (the same plan and verdict "
                        "under any load), or this process's CPU time ('cpu') or the wall-clock time ('wall'), "
                        "which depend on the load (default: the problem's backend.options.time_clock, else work)")
    p.add_argument("--no-diagnose", action="store_true", help="skip relaxing families on failure")
    p.add_argument("--no-sim", action="store_true", help="skip the Drake simulation check")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--html", action="store_true", help="also write OUT/replay.html (Meshcat replay)")
    shown = p.add_mutually_exclusive_group()
    shown.add_argument("--full", action="store_true", help="print every constraint row and criterion")
    shown.add_argument("--json", action="store_true", help="print the summary as JSON (nothing else on stdout)")
    shown.add_argument("-q", "--quiet", action="store_true", help="print the verdict line only")
    p.set_defaults(func=cmd_solve)

    r = sub.add_parser("retime", help="time-parameterise a joint path (TOPPRA + Ruckig) and verify the limits",
                       description="Retime a joint path. A tbbf solve output (OUT/joint_path.npz) is retimed under "
                                   "the limits, payloads and clearance its hand-off record names, as tbbf solve "
                                   "does; a demonstration .npz is retimed along its own joint path.")
    r.add_argument("path", help="a JointPath .npz (tbbf solve output) or a demonstration .npz")
    r.add_argument("-o", "--output", required=True, help="TimedTrajectory .npz to write")
    r.add_argument("--use-speed-scale", type=positive_float, default=1.0, help="speed factor for Use segments")
    r.add_argument("--stride", type=positive_int, default=2, help="knot stride when retiming a demonstration")
    r.add_argument("--plot", help="PNG of q, dq, ddq against the limits")
    r.add_argument("--overwrite", action="store_true")
    r.add_argument("--force", action="store_true",
                   help="retime the last iterate of a failed transfer, and keep a trajectory whose retiming failed")
    r.set_defaults(func=cmd_retime)

    s = sub.add_parser(
        "simulate", help="check a timed trajectory in a Drake simulation of the scene",
        description="Simulate a TimedTrajectory (.npz) with Drake and check the task's success criteria; writes a "
                    "JSON report, optional PNG plots and an offline HTML replay. A tbbf retime output of a solve "
                    "carries its scene, limits and task: SCENE and --criteria then override them.",
        epilog="Exit status: 0 success, 1 a criterion failed, 2 bad input, 3 the simulation could not run.")
    s.add_argument("trajectory", metavar="TRAJECTORY.npz", help="a TimedTrajectory (tbbf retime output)")
    s.add_argument("scene", metavar="SCENE.json", nargs="?", default=None,
                   help="the scene to simulate in (default: the one the trajectory's hand-off record carries)")
    s.add_argument("--criteria", metavar="CRITERIA.json",
                   help="success criteria (default: the task's, from the hand-off record; without one: grasped "
                        "objects end where the plan puts them, uninvolved objects untouched, tracking and "
                        "torque limits)")
    s.add_argument("-o", "--output", metavar="REPORT.json", help="write the SimReport as JSON")
    s.add_argument("--html", metavar="OUT.html", help="write a self-contained Meshcat replay")
    s.add_argument("--plot", metavar="OUT.png", help="plot contact force, tracking error and torques")
    s.add_argument("--time-step", type=positive_float, metavar="S", default=None,
                   help="discrete plant time step (default SimConfig.time_step)")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("export", help="write a timed trajectory at a fixed rate (CSV/JSON) for a robot",
                       description="Resample a timed trajectory (a result folder or a trajectory .npz) at a fixed "
                                   "rate, check it against the limits it was planned under, and write positions, "
                                   "velocities, accelerations and the gripper command.")
    e.add_argument("source", metavar="OUT/|TRAJECTORY.npz")
    e.add_argument("--format", choices=("csv", "json"), default="csv")
    e.add_argument("--rate", type=positive_float, default=1000.0, metavar="HZ",
                   help="samples per second (default 1000: a Franka's joint-position interface)")
    e.add_argument("-o", "--output", default=None, help="file to write (default: beside the trajectory)")
    e.add_argument("--overwrite", action="store_true")
    e.set_defaults(func=cmd_export)

