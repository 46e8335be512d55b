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
``scene_new.json``          the new scene the plan was made for
``summary.json``            one status per stage and the headline figures
``trajectory.png``          q, dq, ddq against the limits, manipulability, with therblig bands
``sim.png``                 contact force against its band during Use, tracking error, torques
``tcp_paths.png``           the demonstration's and the new TCP paths over the two scene images
``replay.html``             (``html=True``) a self-contained Meshcat replay of the simulation
==========================  =====================================================================

Each stage's failure is a status with a message in ``summary.json``; later stages are skipped.
Inputs are never overwritten.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.demo import atomic_write_bytes
from tbbf_planner.errors import ValidationError

__all__ = ["PipelineResult", "run_problem", "new_scene_of"]

log = logging.getLogger(__name__)


@dataclass
class PipelineResult:
    """Per-stage statuses (always present) and the stage results that exist."""

    transfer_status: str
    timing_status: str = "skipped"
    sim_status: str = "skipped"
    transfer: Any = None
    timing: Any = None
    sim: Any = None
    out_dir: Path | None = None
    times: dict[str, float] = field(default_factory=dict)
    timed_report_satisfied: bool | None = None

    @property
    def success(self) -> bool:
        return self.transfer_status == "solved" and self.timing_status in ("ok", "limits_slowed") and \
            self.sim_status == "success"

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"success": self.success, "transfer": self.transfer_status, "timing": self.timing_status,
                             "simulation": self.sim_status, "times_s": self.times,
                             "timed_report_satisfied": self.timed_report_satisfied}
        if self.timing is not None:
            d["duration_s"] = self.timing.duration
        if self.sim is not None:
            d["failed_criteria"] = [c.name for c in self.sim.failed()] if hasattr(self.sim, "failed") else []
        return d


def new_scene_of(problem):
    """The demonstration's scene with every object moved to its pose in the new layout."""
    scene = problem.scene
    for name, X in problem.X_WO_new.items():
        if name in scene.object_names:
            scene = scene.with_object_pose(name, float(X[0, 3]), float(X[1, 3]), math.atan2(X[1, 0], X[0, 0]))
    return scene


def _write_json(path: Path, data: dict) -> Path:
    return atomic_write_bytes(path, json.dumps(data, indent=1, default=str).encode())


#: families whose rows depend on the plan's (demonstration) timing: on the timed trajectory the timing
#: stage's own 1 kHz verification (``timing.json``) checks joint speeds, accelerations, jerks and torques
_TIMING_FAMILIES = ("joint_velocity", "joint_acceleration")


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


def timed_report(tr, tm) -> dict:
    """The transfer's constraint report re-evaluated on the timed trajectory.

    Every family of the transfer (the same objects) at the configurations where the timed trajectory
    passes each knot (:func:`knot_samples`), except the ones that depend on the plan's timing (joint
    speeds and accelerations, which ``timing.json``'s 1 kHz verification checks at the trajectory's own
    timing, and which this report carries); plus, per segment, how far the timed path strays from the
    optimised knots (rad)."""
    traj = tm.trajectory
    t_k, q_k, dev = knot_samples(tr.path, traj)
    rep = tr.evaluate(q_k)
    entries = [e for e in rep.entries if e.family not in _TIMING_FAMILIES]
    seg_k = np.asarray(tr.path.segment, dtype=int)
    deviation = [{"segment": int(i), "therblig": s.therblig.code, "object": s.obj,
                  "max_rad": float(dev[seg_k == i].max()) if (seg_k == i).any() else 0.0}
                 for i, s in enumerate(tr.path.segments)]
    verified = all(bool(v.get("satisfied", True)) for v in tm.verification)
    return {"format": "tbbf-report-timed", "version": 1, "backend": rep.backend,
            "satisfied": bool(all(e.satisfied for e in entries) and verified),
            "entries": [e.to_dict() for e in entries],
            "t_knot": t_k.tolist(),
            "path_deviation": deviation,
            "timing_families": {"families": list(_TIMING_FAMILIES), "checked_by": "timing.json verification"},
            "timing_verification": tm.verification}


def run_problem(problem, out_dir: str | Path, *, backend: str | None = None, simulate: bool = True,
                html: bool = False, plots: bool = True, diagnose: bool = True, sim_config=None,
                **solver_options) -> PipelineResult:
    """Solve, retime and (by default) simulate a transfer problem, writing the artefacts to ``out_dir``.

    Args:
        problem: a :class:`~tbbf_planner.transfer.TransferProblem` or the path of its YAML file.
        out_dir: result folder (created; files in it are replaced, the problem file never).
        backend: ``"casadi"`` or ``"drake"`` (default: the problem's).
        simulate: run the Drake simulation check.
        html: also write ``replay.html`` (a Meshcat recording; some MB).
        plots: write the PNG plots.
        diagnose: on a failed solve, find the blocking segments and families.
        sim_config: a :class:`~tbbf_planner.sim.simulate.SimConfig` (default: its defaults).
        solver_options: passed to the back-end (e.g. ``max_iter``).
    """
    from tbbf_planner.transfer.pipeline import solve
    from tbbf_planner.transfer.problem import load_problem

    out = Path(out_dir)
    src = None
    if isinstance(problem, (str, Path)):
        src = Path(problem).resolve()
        problem = load_problem(src)
    if out.resolve() == src or out.is_file():
        raise ValidationError("the output must be a folder, not the problem file", file=out, field="-o",
                              expected="a folder")
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}

    t0 = time.perf_counter()
    tr = solve(problem, backend=backend, diagnose=diagnose, **solver_options)
    times["transfer"] = time.perf_counter() - t0
    if tr.path is not None:
        tr.path.save(out / "joint_path.npz", overwrite=True)
    if tr.report is not None:
        _write_json(out / "report.json", tr.report.to_dict())
    d = tr.to_dict()
    d["problem"] = str(src) if src else None
    _write_json(out / "result.json", d)
    res = PipelineResult(tr.status.value, transfer=tr, out_dir=out, times=times)
    scene = new_scene_of(problem)
    atomic_write_bytes(out / "scene_new.json", scene.to_json().encode())
    if not tr.ok:
        _write_json(out / "summary.json", res.to_dict())
        return res

    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.timing import retime

    kin = PandaKinematics()
    masses = {o.spec.name: float(o.spec.mass) for o in scene.objects}
    t0 = time.perf_counter()
    # the cubic TOPPRA times must not come closer to the objects than half the clearance (the transfer's
    # own criterion between knots, see its knot refinement) where its joint-space chord does not
    half = 0.5 * float(problem.limits.clearance)
    check = (lambda Q, k: tr.clearance_at(Q, k) - half) if tr.clearance_at is not None else None
    tm = retime(tr.path, kin=kin, payload_masses=masses, path_check=check)
    times["timing"] = time.perf_counter() - t0
    res.timing, res.timing_status = tm, tm.status.value
    _write_json(out / "timing.json", tm.to_dict())
    if tm.trajectory is None or tm.status.value == "failed":
        _write_json(out / "summary.json", res.to_dict())
        return res
    tm.trajectory.save(out / "trajectory.npz", overwrite=True)
    if tr.evaluate is not None:
        timed = timed_report(tr, tm)
        res.timed_report_satisfied = timed["satisfied"]
        _write_json(out / "report_timed.json", timed)

    if plots:
        from tbbf_planner.data.render import render
        from tbbf_planner.plotting import plot_tcp_paths
        from tbbf_planner.timing.plots import plot_timed_trajectory

        plot_timed_trajectory(tm.trajectory, out / "trajectory.png", limits=kin.limits, kin=kin,
                              manipulability_threshold=getattr(problem.limits, "manipulability_min", None))
        demo = problem.demo
        p_new = kin.fk_batch(tm.trajectory.q[:: max(1, tm.trajectory.t.size // 600)])[:, :3, 3]
        demo_image = demo.image if demo.image is not None else render(problem.scene).rgb
        plot_tcp_paths(problem.scene, demo_image, demo.p_WE, scene, render(scene).rgb, p_new, out / "tcp_paths.png",
                       labels_demo=demo.labels)

    if simulate:
        from tbbf_planner.sim.simulate import simulate as run_sim
        from tbbf_planner.sim.task_criteria import criteria_for_task

        task = problem.demo.meta.get("task")
        criteria = criteria_for_task(task, scene, tm.trajectory) if task else None
        t0 = time.perf_counter()
        sr = run_sim(scene, tm.trajectory, criteria=criteria, html=(out / "replay.html") if html else None,
                     config=sim_config)
        times["simulation"] = time.perf_counter() - t0
        res.sim, res.sim_status = sr, sr.status.value
        sr.save(out / "sim_report.json")
        if plots and sr.log is not None:
            from tbbf_planner.sim.plots import plot_sim

            plot_sim(sr, out / "sim.png", criteria=criteria)
    _write_json(out / "summary.json", res.to_dict())
    return res
