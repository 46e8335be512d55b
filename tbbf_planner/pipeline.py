"""End to end: a transfer problem -> solve -> retime -> simulate, with every artefact written to a folder.

:func:`run_problem` is what ``tbbf solve PROBLEM.yaml -o OUT/`` does. ``OUT/`` then holds

==========================  =====================================================================
``joint_path.npz``          the optimised joint knots (:class:`~tbbf_planner.trajectory.JointPath`)
``report.json``             the per-therblig constraint report of the transfer
``result.json``             the transfer status, solver statistics, blocking segments/families
``trajectory.npz``          the timed trajectory (:class:`~tbbf_planner.trajectory.TimedTrajectory`)
``timing.json``             per-piece timing method, durations, the 1 kHz limit verification
``report_timed.json``       the constraint report re-evaluated on the timed trajectory (where it
                            passes each knot), its path deviation from the knots, the verification
``sim_report.json``         simulation success per criterion and per therblig
``scene_new.json``          the new scene the plan was made for (the perceived one for a problem
                            registered from an image; ``scene_true.json`` beside it where the truth
                            is known, and the simulation and its criteria use that)
``summary.json``            one status per stage and the headline figures
``trajectory.png``          q, dq, ddq against the limits, manipulability, with therblig bands
``sim.png``                 contact force against its band during Use, tracking error, torques
``tcp_paths.png``           the demonstration's and the new TCP paths over the two scene images
``replay.html``             (``html=True``) a self-contained Meshcat replay of the simulation
==========================  =====================================================================

Each stage's failure is a status with a message in ``summary.json``; later stages are skipped.
``summary.json``'s ``judged_in`` says which scene the simulation judged: ``true`` (the true scene of a
perceived problem), ``perceived`` (a perceived problem without its truth: the judge sees only what the
planner saw, logged as a warning) or ``given`` (the problem's own layout). Inputs are never overwritten.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.handoff import OBSTACLE_MODEL, Handoff, file_sha256
from tbbf_planner.io import atomic_write_bytes, write_json
from tbbf_planner.run_folder import RunFolder
from tbbf_planner.stages import load_problem, prepare_problem

if TYPE_CHECKING:
    from tbbf_planner.scene import Scene
    from tbbf_planner.sim.report import SimReport, SimStatus
    from tbbf_planner.timing.retime import TimingConfig, TimingResult, TimingStatus
    from tbbf_planner.trajectory import JointPath, TimedTrajectory
    from tbbf_planner.transfer.evaluator import PlanEvaluator
    from tbbf_planner.transfer.problem import TransferProblem
    from tbbf_planner.transfer.solve import TransferResult, TransferStatus

__all__ = ["PipelineResult", "run_problem", "run_prepared", "independent_limit_check", "new_scene_of", "make_handoff", "retime_stage", "simulate_stage",
           "timed_report", "knot_samples", "downstream_stages"]

log = logging.getLogger(__name__)


@dataclass
class PipelineResult:
    """Per-stage statuses and the stage results that exist.

    ``transfer_status`` is always present; ``timing_status`` and ``sim_status`` are None where the stage
    did not run (``summary.json`` says "skipped")."""

    transfer_status: TransferStatus
    timing_status: TimingStatus | None = None
    sim_status: SimStatus | None = None
    transfer: TransferResult | None = None
    timing: TimingResult | None = None
    sim: SimReport | None = None
    out_dir: Path | None = None
    times: dict[str, float] = field(default_factory=dict)
    timed_report_satisfied: bool | None = None
    #: an independent check of the timed trajectory, resampled at 1 kHz, against the limits the problem
    #: names (:func:`tbbf_planner.export.check_limits`): what it breaks (None: not checked)
    limit_violations: list[dict] | None = None
    #: the scene the simulation judged in: "true", "perceived" or "given" (module docstring); None: not simulated
    judged_in: str | None = None

    @property
    def success(self) -> bool:
        """Every stage succeeded AND the independent limit check found nothing: no verdict of success
        rests on the stages' own checks alone."""
        return _value(self.transfer_status) == "solved" and _value(self.timing_status) in ("ok", "limits_slowed") \
            and _value(self.sim_status) == "success" and self.limit_violations == []

    @property
    def verdict(self) -> str:
        """One word for the run: ``success``; the transfer's failure (``infeasible``, ...); ``timing_failed``;
        ``planned`` (solved and retimed, not simulated: no verdict of success); the simulation's ``failed`` or
        ``sim_error``."""
        if self.success:
            return "success"
        if _value(self.transfer_status) != "solved":
            return _value(self.transfer_status)
        if _value(self.timing_status) not in ("ok", "limits_slowed"):
            return "timing_failed"
        if self.limit_violations:
            return "limits_violated"
        if self.sim_status is None:
            return "planned"
        return _value(self.sim_status)

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"success": self.success, "verdict": self.verdict, "transfer": _value(self.transfer_status),
                             "timing": _value(self.timing_status), "simulation": _value(self.sim_status),
                             "times_s": self.times, "timed_report_satisfied": self.timed_report_satisfied,
                             "limit_violations": self.limit_violations, "judged_in": self.judged_in}
        if self.timing is not None:
            d["duration_s"] = self.timing.duration
        if self.sim is not None:
            d["failed_criteria"] = [c.name for c in self.sim.failed()]
        return d


def _value(status) -> str:
    return "skipped" if status is None else str(getattr(status, "value", status))


def new_scene_of(problem: TransferProblem) -> Scene:
    """The demonstration's scene with every object moved to its pose in the new layout."""
    scene = problem.scene
    for name, X in problem.X_WO_new.items():
        if name in scene.object_names:
            scene = scene.with_object_pose(name, float(X[0, 3]), float(X[1, 3]), math.atan2(X[1, 0], X[0, 0]))
    return scene


def _held_per_segment(path: JointPath) -> tuple[str | None, ...]:
    """The object held during each segment of ``path`` (at its middle knot), from the gripper events."""
    events = sorted(path.events, key=lambda e: e.at)
    out = []
    for seg in path.segments:
        mid, held = 0.5 * (seg.start + seg.stop - 1), None
        for e in events:
            if e.at <= mid:
                held = e.obj if e.action == "close" else None
        out.append(held)
    return tuple(out)


#: where the judge's demonstrated effects come from: the demonstration's own bound labels, or (a
#: demonstration without them) the segments the planner was given
JUDGE_SEGMENTS = ("labels", "planned")


def judge_segments(problem: TransferProblem) -> tuple[list, str]:
    """The segments the judge measures the demonstration's effects on, and where they come from (an item
    of :data:`JUDGE_SEGMENTS`).

    The demonstration's own labels, where every Grasp, Use and Release among them names its object (a
    generated demonstration's ground truth, or a user's labelled recording): a predicted segmentation
    that split, merged, shortened or mis-bound a Use then plans a run that is judged against what the
    demonstration really did. Otherwise the problem's segments (given or predicted), logged."""
    from tbbf_planner.therbligs import Therblig

    acts = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)
    own = problem.demo.segments
    if own and all(s.obj for s in own if s.therblig in acts):
        return list(own), "labels"
    log.info("the demonstration has no bound labels: its effects are measured on the planner's segments")
    return list(problem.segments), "planned"


def make_handoff(problem: TransferProblem, path: JointPath, scene: Scene | None = None, *,
                 true_scene: Scene | None = None) -> Handoff:
    """The record the stages after the transfer rebuild their inputs from (see :mod:`tbbf_planner.handoff`).

    ``scene`` (default :func:`new_scene_of`) is the scene planned in; ``true_scene`` (default the
    problem's ``true_scene``) the one the simulation judges in, where it differs.

    The demonstration's effects on its objects (what the judge compares the run with) are measured in the
    demonstration's own scene, on its own labelled segments where it has them (:func:`judge_segments`):
    the judge does not inherit the planner's segmentation; a demonstration without a scene gives none
    (weaker criteria, logged)."""
    from tbbf_planner.sim.effects import demo_effects

    scene = new_scene_of(problem) if scene is None else scene
    true_scene = problem.true_scene if true_scene is None else true_scene
    effects = None
    if problem.demo.scene is not None and problem.demo.meta.get("task"):
        segs, origin = judge_segments(problem)
        effects = {**demo_effects(problem.demo, segs), "segments_from": origin}
    src = Path(problem.source).resolve() if problem.source else None
    lim_file = problem.limits.file
    task = problem.demo.meta.get("task")
    clearance = float(problem.limits.clearance)
    return Handoff(problem=str(src) if src else None, problem_sha256=file_sha256(src) if src else None,
                   limits_file=str(Path(lim_file).resolve()) if lim_file else None,
                   task=str(task) if task else None, scene=scene.to_dict(),
                   payload_masses={o.spec.name: float(o.spec.mass) for o in scene.objects},
                   held=_held_per_segment(path), clearance=clearance,
                   # the cubic TOPPRA times must not come closer to the objects than half the clearance (the
                   # transfer's own criterion between knots, see its knot refinement)
                   retime_clearance=0.5 * clearance, obstacle_model=OBSTACLE_MODEL, effects=effects,
                   true_scene=None if true_scene is None else true_scene.to_dict(), perceived=bool(problem.perceived))


def _with_handoff(artefact, ho: Handoff, **extra: Any):
    return replace(artefact, meta={**artefact.meta, **extra, "handoff": ho.to_dict()})


def _problem_of(ho: Handoff, problem: TransferProblem | None) -> TransferProblem:
    if problem is not None:
        return problem
    return load_problem(ho.check_problem_file())


def retime_stage(path: JointPath, *, problem: TransferProblem | None = None,
                 config: TimingConfig | None = None) -> TimingResult:
    """Retime a transfer's joint path under everything its hand-off record names.

    The robot's limits file, the payload masses and the clearance check between knots (the transfer's
    clearance families rebuilt from problem + path, :class:`~tbbf_planner.transfer.evaluator.PlanEvaluator`)
    come from ``path.meta["handoff"]``; ``problem`` (default: loaded from the file the record names, checked
    unchanged) is the problem the path was solved for. The timed trajectory carries the same record.

    Raises:
        ValidationError: ``path`` has no hand-off record, or the problem file is gone or changed.
    """
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.timing import retime
    from tbbf_planner.transfer.evaluator import PlanEvaluator

    ho = Handoff.of(path)
    problem = _problem_of(ho, problem)
    limits = ho.panda_limits()
    kin = PandaKinematics(limits=limits)
    ev = PlanEvaluator.from_path(problem, path)
    margin = ho.retime_clearance

    def check(Q: np.ndarray, knot: np.ndarray) -> np.ndarray:
        return ev.clearance_at(Q, knot) - margin

    tm = retime(path, config=config, kin=kin, limits=limits, payload_masses=ho.payload_masses, path_check=check)
    if tm.trajectory is not None:
        tm = replace(tm, trajectory=_with_handoff(tm.trajectory, ho))
    return tm


def simulate_stage(traj: TimedTrajectory, *, scene: Scene | None = None, criteria=None, config=None,
                   html: str | Path | None = None, progress=None) -> tuple[SimReport, Any]:
    """Simulate a timed trajectory in the scene, under the limits and with the task's success criteria
    its hand-off record names (``scene`` / ``criteria`` override them; ``progress`` goes to
    :func:`~tbbf_planner.sim.simulate.simulate`). The scene is the record's true scene where it has one
    (:meth:`~tbbf_planner.handoff.Handoff.judge_scene`), and the criteria are built from that scene: every
    target of a perceived plan is the true scene's. Returns ``(report, criteria)``."""
    from tbbf_planner.sim.simulate import simulate
    from tbbf_planner.sim.task_criteria import criteria_for_task

    ho = Handoff.of(traj)
    scene = ho.judge_scene()[0] if scene is None else scene
    if criteria is None and ho.task:
        criteria = criteria_for_task(ho.task, scene, traj, effects=ho.effects)
    sr = simulate(scene, traj, criteria=criteria, html=html, config=config, limits=ho.panda_limits(),
                  progress=progress)
    return sr, criteria


def independent_limit_check(traj: TimedTrajectory, rate_hz: float = 1000.0) -> list[dict]:
    """What ``traj`` breaks of the limits its hand-off record names, checked apart from the retiming's own
    verification: resampled at ``rate_hz`` (a Franka's control rate), positions, speeds, accelerations and
    jerks against the limits file (:func:`tbbf_planner.export.check_limits`). Empty: nothing."""
    from tbbf_planner.export import check_limits, resample

    return check_limits(resample(traj, rate_hz), Handoff.of(traj).panda_limits())


def knot_samples(path, traj) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the timed trajectory passes each knot of the joint path: ``(t (N,) s, q (N, 7), deviation (N,)
    rad)``. Per knot, the sample of ``traj`` nearest to it in joint space (max-norm) among the samples of
    its own segment and its neighbours (retiming may move a boundary by a knot), refined between the
    neighbouring samples by a golden-section search on ``traj.at``."""
    Q = np.asarray(path.q, dtype=float)
    seg_k = np.asarray(path.segment, dtype=int)
    seg_t = np.asarray(traj.segment, dtype=int)
    tt = np.asarray(traj.t, dtype=float)
    t_k, q_k, dev = np.zeros(Q.shape[0]), np.zeros_like(Q), np.zeros(Q.shape[0])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    for k in range(Q.shape[0]):
        cand = np.flatnonzero(np.abs(seg_t - seg_k[k]) <= 1)
        if cand.size == 0:
            cand = np.arange(seg_t.size)
        j = int(cand[np.argmin(np.abs(traj.q[cand] - Q[k]).max(axis=1))])

        def dist(t: float) -> float:
            return float(np.abs(traj.at(t)[0] - Q[k]).max())

        a, b = tt[max(j - 1, 0)], tt[min(j + 1, tt.size - 1)]
        for _ in range(30):  # the interval shrinks to 1e-6 of its size
            c, d = b - g * (b - a), a + g * (b - a)
            if dist(c) < dist(d):
                b = d
            else:
                a = c
        t_best = 0.5 * (a + b) if dist(0.5 * (a + b)) <= dist(tt[j]) else tt[j]
        t_k[k], q_k[k] = t_best, traj.at(t_best)[0]
        dev[k] = float(np.abs(q_k[k] - Q[k]).max())
    return t_k, q_k, dev


def timed_report(evaluator: PlanEvaluator, path: JointPath, tm: TimingResult) -> dict:
    """The transfer's constraint report re-evaluated on the timed trajectory.

    Every family of the transfer (``evaluator``: rebuilt from problem + ``path``) at the configurations
    where the timed trajectory passes each knot (:func:`knot_samples`), except the ones that depend on the
    plan's timing (joint speeds and accelerations, which ``timing.json``'s 1 kHz verification checks at the
    trajectory's own timing, and which this report carries); plus, per segment, how far the timed path
    strays from the optimised knots (rad)."""
    traj = tm.trajectory
    t_k, q_k, dev = knot_samples(path, traj)
    rep = evaluator.report(q_k)
    # families whose rows depend on the plan's (demonstration) timing: on the timed trajectory the timing
    # stage's own 1 kHz verification (``timing.json``) checks joint speeds, accelerations, jerks and torques
    timing_families = tuple(f.name for f in evaluator.families if f.timing_dependent)
    entries = [e for e in rep.entries if e.family not in timing_families]
    seg_k = np.asarray(path.segment, dtype=int)
    deviation = [{"segment": int(i), "therblig": s.therblig.code, "object": s.obj,
                  "max_rad": float(dev[seg_k == i].max()) if (seg_k == i).any() else 0.0}
                 for i, s in enumerate(path.segments)]
    verified = all(bool(v.get("satisfied", True)) for v in tm.verification)
    return {"format": "tbbf-report-timed", "version": 1, "backend": rep.backend,
            "satisfied": bool(all(e.satisfied for e in entries) and verified),
            "entries": [e.to_dict() for e in entries],
            "t_knot": t_k.tolist(),
            "path_deviation": deviation,
            "timing_families": {"families": list(timing_families), "checked_by": "timing.json verification"},
            "timing_verification": tm.verification}


def run_problem(problem, out_dir: str | Path, *, backend: str | None = None, simulate: bool = True,
                html: bool = False, plots: bool = True, diagnose: bool = True, sim_config=None,
                sim_progress=None, sim_scene: Scene | None = None, **solver_options) -> PipelineResult:
    """Solve, retime and (by default) simulate a transfer problem, writing the artefacts to ``out_dir``.

    Each stage reads the previous stage's saved file (the joint path, then the timed trajectory) and the
    hand-off record in it (:mod:`tbbf_planner.handoff`), exactly as ``tbbf retime`` and ``tbbf simulate``
    do, so the stages run one by one from the command line reproduce this run.

    Args:
        problem: a :class:`~tbbf_planner.transfer.TransferProblem` or the path of its YAML file.
        out_dir: result folder (created). The run takes it over (:class:`~tbbf_planner.run_folder.RunFolder`):
            a lock, ``manifest.json`` first, an earlier run's artefacts moved to ``previous/``, the verdict
            last; the problem file is never touched.
        backend: ``"casadi"`` or ``"drake"`` (default: the problem's).
        simulate: run the Drake simulation check.
        html: also write ``replay.html`` (a Meshcat recording; some MB).
        plots: write the PNG plots.
        diagnose: on a failed solve, find the blocking segments and families.
        sim_config: a :class:`~tbbf_planner.sim.simulate.SimConfig` (default: its defaults).
        sim_progress: ``progress(done, total)`` (simulated s) for the simulation, or None.
        sim_scene: the true new scene to simulate and judge in, where the problem was planned on another
            (a perceived one); default the problem's ``true_scene`` (None: the planned scene).
        solver_options: passed to the back-end (e.g. ``max_iter``).
    """
    out, src = _output_folder(problem, out_dir)
    inputs = {"problem": str(src) if src else None, "backend": backend, "simulate": simulate}
    with RunFolder(out, command="solve", inputs=inputs) as run:
        if src is not None:  # (register ->) segment -> bind -> build, each step's artefact in out
            problem = prepare_problem(src, out)
        if sim_scene is not None:
            problem = replace(problem, true_scene=_scene_arg(sim_scene))
        res = _run_stages(problem, src, out, backend=backend, simulate=simulate, html=html, plots=plots,
                          diagnose=diagnose, sim_config=sim_config, sim_progress=sim_progress, **solver_options)
        run.finish(res.verdict, summary=res.to_dict())
    return res


def run_prepared(prepare, out_dir: str | Path, *, command: str = "run", inputs: dict | None = None,
                 backend: str | None = None, simulate: bool = True, html: bool = False, plots: bool = True,
                 diagnose: bool = True, sim_config=None, sim_progress=None, **solver_options) -> PipelineResult:
    """:func:`run_problem` for a problem that ``prepare(out)`` builds inside the run's folder, so that the
    front stages' artefacts (segments, bindings, registration) are part of the run (``tbbf run``,
    :func:`tbbf_planner.run_images.run_from_images`). The other arguments are :func:`run_problem`'s."""
    out = Path(out_dir)
    with RunFolder(out, command=command, inputs=dict(inputs or {})) as run:
        problem = prepare(out)
        res = _run_stages(problem, None, out, backend=backend, simulate=simulate, html=html, plots=plots,
                          diagnose=diagnose, sim_config=sim_config, sim_progress=sim_progress, **solver_options)
        run.finish(res.verdict, summary=res.to_dict())
    return res


def _run_stages(problem: TransferProblem, src: Path | None, out: Path, *, backend, simulate, html, plots, diagnose,
                sim_config, sim_progress=None, **solver_options) -> PipelineResult:
    """The stages of :func:`run_problem`, each reading the previous stage's saved file."""
    from tbbf_planner.transfer import solve

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    tr = solve(problem, backend=backend, diagnose=diagnose, **solver_options)
    times["transfer"] = time.perf_counter() - t0
    scene = new_scene_of(problem)
    if tr.path is not None:
        _with_handoff(tr.path, make_handoff(problem, tr.path, scene), transfer_status=tr.status.value).save(
            out / "joint_path.npz", overwrite=True)
    if problem.true_scene is not None:
        atomic_write_bytes(out / "scene_true.json", problem.true_scene.to_json().encode())
    if tr.report is not None:
        write_json(out / "report.json", tr.report.to_dict())
    d = tr.to_dict()
    d["problem"] = str(src) if src else None
    write_json(out / "result.json", d)
    res = PipelineResult(tr.status, transfer=tr, out_dir=out, times=times)
    atomic_write_bytes(out / "scene_new.json", scene.to_json().encode())
    if not tr.ok:
        write_json(out / "summary.json", res.to_dict())
        return res

    downstream_stages(problem, out, res, simulate=simulate, sim_config=sim_config, html=html, plots=plots,
                      sim_progress=sim_progress, scene=scene)
    write_json(out / "summary.json", res.to_dict())
    return res


def downstream_stages(problem: TransferProblem, out: Path, res: PipelineResult, *, simulate: bool = True,
                      sim_config=None, html: bool = False, plots: bool = False, sim_progress=None,
                      scene: Scene | None = None) -> PipelineResult:
    """The stages after the transfer, on the joint path saved in ``out/joint_path.npz`` (whoever planned
    it: the planner, or a baseline of :mod:`tbbf_planner.baselines`): retime, the independent 1 kHz limit
    check, the constraint report on the timed trajectory, the plots and the simulation, each reading the
    previous stage's saved file. Fills ``res`` (its times, timing, limit violations, simulation) and
    returns it; ``summary.json`` is the caller's."""
    from tbbf_planner.trajectory import JointPath, TimedTrajectory
    from tbbf_planner.transfer.evaluator import PlanEvaluator

    path = JointPath.load(out / "joint_path.npz")  # the stage's saved output is the next stage's input
    t0 = time.perf_counter()
    tm = retime_stage(path, problem=problem)
    res.times["timing"] = time.perf_counter() - t0
    res.timing, res.timing_status = tm, tm.status
    write_json(out / "timing.json", tm.to_dict())
    if tm.trajectory is None or tm.status.value == "failed":
        return res
    tm.trajectory.save(out / "trajectory.npz", overwrite=True)
    traj = TimedTrajectory.load(out / "trajectory.npz")
    res.limit_violations = independent_limit_check(traj)
    timed = timed_report(PlanEvaluator.from_path(problem, path), path, tm)
    res.timed_report_satisfied = timed["satisfied"]
    write_json(out / "report_timed.json", timed)
    if plots:
        _plot_transfer(problem, scene if scene is not None else new_scene_of(problem), traj, out)
    if simulate:
        res.judged_in = Handoff.of(traj).judge_scene()[1]
        if res.judged_in == "perceived":
            log.warning("no true scene is known: the simulation judges in the perceived scene it planned on")
        t0 = time.perf_counter()
        sr, criteria = simulate_stage(traj, config=sim_config, html=(out / "replay.html") if html else None,
                                      progress=sim_progress)
        res.times["simulation"] = time.perf_counter() - t0
        res.sim, res.sim_status = sr, sr.status
        sr.save(out / "sim_report.json")
        if plots and sr.log is not None:
            from tbbf_planner.sim.plots import plot_sim

            plot_sim(sr, out / "sim.png", criteria=criteria)
    return res


def _scene_arg(scene) -> Scene:
    """A :class:`~tbbf_planner.scene.Scene` from a Scene or its dict (``sim_scene=``)."""
    from tbbf_planner.scene import Scene

    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, dict):
        return Scene.from_dict(scene)
    raise ValidationError(f"sim_scene is {type(scene).__name__}", field="sim_scene", expected="a Scene or its dict")


def _output_folder(problem, out_dir: str | Path) -> tuple[Path, Path | None]:
    """The output folder and the problem file (None for a problem built in code); the two must differ."""
    from tbbf_planner._validate import check_type
    from tbbf_planner.transfer.problem import TransferProblem

    check_type(problem, (str, Path, TransferProblem), "problem", "a TransferProblem or a problem file path")
    check_type(out_dir, (str, Path), "out_dir", "a folder path (str or Path)")
    out = Path(out_dir)
    src = Path(problem).resolve() if isinstance(problem, (str, Path)) else None
    if src is not None and out.resolve() == src:
        raise ValidationError("the output must be a folder, not the problem file", file=out, field="-o",
                              expected="a folder")
    return out, src


def _plot_transfer(problem: TransferProblem, scene: Scene, traj: TimedTrajectory, out: Path) -> None:
    """``trajectory.png`` (q, dq, ddq against the problem's limits) and ``tcp_paths.png``."""
    from tbbf_planner.data.render import render
    from tbbf_planner.plotting import plot_tcp_paths
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.timing.plots import plot_timed_trajectory

    kin = PandaKinematics(limits=problem.panda_limits())
    plot_timed_trajectory(traj, out / "trajectory.png", limits=kin.limits, kin=kin,
                          manipulability_threshold=getattr(problem.limits, "manipulability_min", None))
    demo = problem.demo
    p_new = kin.fk_batch(traj.q[:: max(1, traj.t.size // 600)])[:, :3, 3]
    demo_image = demo.image if demo.image is not None else render(problem.scene).rgb
    plot_tcp_paths(problem.scene, demo_image, demo.p_WE, scene, render(scene).rgb, p_new, out / "tcp_paths.png",
                   labels_demo=demo.labels)
