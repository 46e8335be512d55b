"""The Drake simulation check of a timed trajectory in a scene: :func:`simulate`.

:func:`simulate` builds the diagram (:func:`tbbf_planner.sim.diagram.build_diagram`), runs it over the
trajectory and ``SimConfig.settle_time`` beyond, and checks the criteria on the log
(:func:`tbbf_planner.sim.report.evaluate`).

Grasps are weld constraints built at the *planned* hand-to-object pose
``X_HO = X_WH(q(t_close))⁻¹ X_WO`` (:func:`~tbbf_planner.sim.planned.planned_object_poses`). At the
close, the weld is switched on only if the fingers hold the object as it lies in the simulation
(:func:`~tbbf_planner.sim.grasp_check.check_grasp`: the closing line through both fingertip pads meets
the object, within the hand's stroke, its contact normals within the pads' friction cone) and the
object lies within ``GraspConfig.max_weld_gap`` / ``max_weld_angle`` of where the weld holds it (a
knocked or slid object is not snapped back). Otherwise the grasp fails and the object stays where it
is, as a real gripper would leave it. Each close event's outcome is reported in
``metrics['weld_snap']``: whether it was welded, why not (``reason``: "contact", "width", "tilt" or
"moved"), the weld's residual (m, deg) and the grasp check's figures (``grasp_offset``,
``grasp_tilt_deg``, ...). The weld is switched off at the matching open.

Objects the plan never acts on sleep, held at their scene poses, until something comes within
``SimConfig.sleep_margin`` of them (:mod:`tbbf_planner.sim.sleep`; ``metrics['woken']``: when each woke,
``metrics['asleep_at_end']``: those that slept all run).

The run logs every ``SimConfig.sample_dt`` (``log_dt``, or every plant step): joint tracking error,
applied arm torques and the limits they are checked against, finger openings, the net contact force on
the hand and the held object from the environment, contacts of the robot (or the held object) with
every other object, and all object poses. The tracking error is the arm's distance to the set-point it
was commanded: the planned ``q(t)`` plus the force loop's shift
(:class:`~tbbf_planner.sim.force_loop.ForceLoop`), which in a contact phase moves the set-point to reach
the planned force; ``metrics['setpoint_shift']`` reports
that shift (joints and TCP) and the arm's distance to the plan itself (:func:`shift_metrics`).
:func:`simulate` never raises on a simulation failure: it returns a :class:`SimReport` with
status SIM_ERROR and the reason.

Light at load time (numpy); pydrake loads when :func:`simulate` runs.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.robot.limits import PandaLimits
from tbbf_planner.sim.config import (ArmControlConfig, ContactConfig, ForceConfig, GraspConfig, ReplayConfig,
                                     SimConfig)
from tbbf_planner.sim.contacts import log_contacts
from tbbf_planner.sim.criteria import SuccessCriteria, TargetPose
from tbbf_planner.sim.grasp_check import check_grasp
from tbbf_planner.sim.planned import pair_events, planned_object_poses
from tbbf_planner.sim.report import SimLog, SimReport, SimStatus, evaluate

__all__ = ["SimConfig", "ContactConfig", "ArmControlConfig", "GraspConfig", "ForceConfig", "ReplayConfig",
           "simulate", "default_criteria", "planned_object_poses"]

log = logging.getLogger(__name__)


def default_criteria(scene, traj, **kw) -> SuccessCriteria:
    """Criteria from the trajectory alone: every grasped object ends where the plan releases it
    (:func:`planned_object_poses`), and every object never grasped nor named by a segment must not be
    touched. ``kw`` go to :class:`SuccessCriteria`."""
    final, _ = planned_object_poses(scene, traj)
    grasped = {e.obj for e in traj.events}
    involved = grasped | {s.obj for s in traj.segments if s.obj}
    targets = tuple(TargetPose(o, final[o]) for o in sorted(grasped))
    untouchable = tuple(n for n in scene.object_names if n not in involved)
    return SuccessCriteria(targets=targets, untouchable=untouchable, **kw)


def _seg_times(traj) -> list[tuple[int, str, str | None, float, float]]:
    """``(index, therblig code, object, t_start, t_stop)`` s per segment of ``traj``."""
    out = []
    tt = traj.t
    for i, s in enumerate(traj.segments):
        a = float(tt[min(s.start, tt.size - 1)])
        b = float(tt[min(s.stop, tt.size - 1)]) if s.stop < tt.size else float(tt[-1]) + 1e-9
        out.append((i, s.therblig.code, s.obj, a, b))
    return out


def _check_inputs(scene, traj, limits) -> None:
    from tbbf_planner.scene import Scene
    from tbbf_planner.trajectory import TimedTrajectory

    if not isinstance(scene, Scene):
        raise ValidationError(f"scene is {type(scene).__name__}", field="scene", expected="a Scene")
    if not isinstance(traj, TimedTrajectory):
        raise ValidationError(f"traj is {type(traj).__name__}", field="traj", expected="a TimedTrajectory")
    if limits is not None and not isinstance(limits, PandaLimits):
        raise ValidationError(f"limits is {type(limits).__name__}", field="limits",
                              expected="a PandaLimits or None")
    traj.validate()


def simulate(scene, traj, *, criteria: SuccessCriteria | None = None, config: SimConfig | None = None,
             html: str | Path | None = None, limits: PandaLimits | None = None,
             progress=None) -> SimReport:
    """Simulate ``traj`` in ``scene`` and check ``criteria``.

    Args:
        scene: :class:`tbbf_planner.scene.Scene`, the new scene (objects at their start poses).
        traj: :class:`tbbf_planner.trajectory.TimedTrajectory` with gripper events (``at`` in s).
        criteria: what must hold (default :func:`default_criteria`: grasped objects end where the plan
            puts them, uninvolved objects untouched, tracking and torque limits).
        config: :class:`SimConfig` (default ``SimConfig()``).
        html: if given, write a self-contained Meshcat replay (one offline HTML file) there.
        limits: the Panda's limits the simulated robot is built with and checked against (the torque
            ratio's ``tau_max``, in the log and the criteria); default the datasheet's
            (:meth:`PandaLimits.load`).
        progress: if given, called as ``progress(done, total)`` (simulated seconds) as the run advances,
            once per logged sample (``SimConfig.sample_dt``), and with ``done == total`` at the end.

    Returns:
        :class:`SimReport`; SIM_ERROR (with ``diagnosis``) if the simulation could not be built or run.

    Raises:
        ValidationError: ``scene``/``traj``/``criteria``/``limits`` are malformed (wrong types, events or
            criteria naming objects not in the scene).
        ModelError: ``limits`` are for other joints than the robot's.
    """
    cfg = config if config is not None else SimConfig()
    _check_inputs(scene, traj, limits)
    names = list(scene.object_names)
    grasps = pair_events(traj, names)
    if criteria is None:
        criteria = default_criteria(scene, traj)
    criteria.check_objects(names)
    seg_times = _seg_times(traj)
    t_wall0 = time.perf_counter()
    meshcat = None
    try:
        _, X_HOs = planned_object_poses(scene, traj)
        if html is not None:
            from pydrake.geometry import Meshcat

            meshcat = Meshcat()
        from tbbf_planner.sim.diagram import build_diagram

        sim = build_diagram(scene, traj, cfg, grasps, X_HOs, meshcat=meshcat, limits=limits)
        t_build = time.perf_counter() - t_wall0
        log_, metrics = _run(sim, scene, traj, cfg, progress)
    except TbbfError:
        raise
    except Exception as exc:  # noqa: BLE001 - Drake raises RuntimeError subclasses; report, never crash
        log.warning("simulation failed: %s", exc)
        return SimReport(SimStatus.SIM_ERROR, diagnosis=(f"{type(exc).__name__}: {exc}",),
                         metrics={"wall_time": time.perf_counter() - t_wall0})
    metrics["build_time"] = t_build
    report = evaluate(criteria, log_, seg_times, metrics)
    if html is not None:
        from tbbf_planner.sim.replay import write_replay

        out = write_replay(meshcat, sim.visualizer, scene, html)
        report = SimReport(report.status, report.criteria, report.segments, report.contacts, report.diagnosis,
                           report.metrics, report.log, str(out))
    log.info("simulate: %s in %.1f s wall for %.1f s sim (x%.1f real time)", report.status.value,
             metrics["wall_time"], metrics["sim_time"], metrics["real_time_factor"])
    return report


# ------------------------------------------------------------------------------------------ running
class _Grip:
    """The grasp state of a run: which weld is on, the held object, and each close event's outcome
    (``snaps``, ``metrics['weld_snap']``)."""

    def __init__(self, sim, plant_context, grasp: GraspConfig, specs: dict) -> None:
        self.sim, self.pc, self.cfg, self.specs = sim, plant_context, grasp, specs
        self.held = ""
        self.active: int | None = None
        self.snaps: list[dict] = []

    def switch(self, k: int, on: bool) -> None:
        """Switch weld ``k`` on if the fingers hold the object as it lies
        (:func:`~tbbf_planner.sim.grasp_check.check_grasp`) and the weld would move it by at most
        ``GraspConfig.max_weld_gap`` / ``max_weld_angle``; or off (if it is the active one)."""
        sim, plant, pc = self.sim, self.sim.plant, self.pc
        w = sim.welds[k]
        if on:
            g = self.cfg
            X_WH = plant.EvalBodyPoseInWorld(pc, sim.hand).GetAsMatrix4()
            X_WO = plant.EvalBodyPoseInWorld(pc, sim.bodies[w.obj]).GetAsMatrix4()
            X_want = X_WH @ w.X_HO
            gap = float(np.linalg.norm(X_want[:3, 3] - X_WO[:3, 3]))
            ang = math.degrees(math.acos(np.clip((np.trace(X_want[:3, :3].T @ X_WO[:3, :3]) - 1) / 2, -1, 1)))
            X_OE = np.linalg.inv(X_WO) @ X_WH @ np.asarray(sim.panda.handles.description.X_HE)
            chk = check_grasp(self.specs[w.obj], X_OE, pad_width=g.pad_width, pad_height=g.pad_height,
                              max_opening=g.max_opening, pad_friction=g.pad_friction)
            reason = chk.reason
            if not reason and (gap > g.max_weld_gap or ang > g.max_weld_angle):
                reason = "moved"  # the object is not where the weld would hold it: it was knocked or slid
            ok = not reason
            self.snaps.append({"object": w.obj, "t": float(w.t_close), "position": gap, "angle_deg": ang,
                               "planned_tcp_to_object": w.tcp_gap, "welded": ok, "reason": reason,
                               **{f"grasp_{key}": v for key, v in chk.to_dict().items() if key not in ("held", "reason")}})
            if not ok:
                log.info("grasp of %r at %.2f s failed (%s): offset %.4f m, tilt %.1f deg, object %.4f m / %.1f deg "
                         "from the weld pose", w.obj, w.t_close, reason, chk.offset, chk.tilt_deg, gap, ang)
                return
            plant.SetConstraintActiveStatus(pc, w.constraint, True)
            self.held, self.active = w.obj, k
        elif self.active == k:
            plant.SetConstraintActiveStatus(pc, w.constraint, False)
            self.held, self.active = "", None
        if sim.force_loop is not None:
            sim.force_loop.held = self.held


class _Recorder:
    """The logged signals of a run, one row per logged time (see :class:`SimLog`).

    ``q_des`` is logged as the arm's commanded set-point: the planned ``q(t)`` plus the force loop's
    shift ``Δq`` (:class:`~tbbf_planner.sim.force_loop.ForceLoop`, output ``dx_desired``), the same sum
    the joint controllers are fed. The shift is kept apart (``shift``) for :func:`shift_metrics`.
    """

    def __init__(self, sim, n: int, root=None) -> None:
        self.sim = sim
        self.names = list(sim.bodies)
        self.q, self.tau, self.finger = np.zeros((n, 7)), np.zeros((n, 7)), np.zeros((n, 2))
        self.shift = np.zeros((n, 7))
        self.env, self.p_WE = np.zeros(n), np.zeros((n, 3))
        self.poses = {nm: np.zeros((n, 4, 4)) for nm in self.names}
        self.touches = {nm: np.zeros(n) for nm in self.names}
        self.touch_body = {nm: np.full(n, "", dtype=object) for nm in self.names}
        self.held = np.full(n, "", dtype=object)
        self.net_u = sim.plant.get_net_actuation_output_port()  # what the actuators apply (controller + PD)
        self.contact_results = sim.plant.get_contact_results_output_port()
        fl = sim.force_loop
        self._fl_ctx = fl.GetMyContextFromRoot(root) if fl is not None and root is not None else None

    def record(self, i: int, pc, held: str) -> np.ndarray:
        """Log row ``i`` from the plant context ``pc``; returns the plant's positions."""
        sim, plant, panda = self.sim, self.sim.plant, self.sim.panda
        q = plant.GetPositions(pc)
        self.q[i] = q[panda.arm_q_indices]
        self.finger[i] = q[panda.finger_q_indices]
        self.tau[i] = self.net_u.Eval(pc)[panda.arm_actuator_indices]
        if self._fl_ctx is not None:  # the force loop's set-point shift, as the controllers see it now
            self.shift[i] = np.asarray(sim.force_loop.get_output_port(0).Eval(self._fl_ctx))[:7]
        self.p_WE[i] = plant.CalcRelativeTransform(pc, plant.world_frame(), panda.tcp_frame).translation()
        for nm in self.names:
            self.poses[nm][i] = plant.EvalBodyPoseInWorld(pc, sim.bodies[nm]).GetAsMatrix4()
        self.held[i] = held
        log_contacts(self.contact_results.Eval(pc), sim.labels, held, i, self.env, self.touches, self.touch_body)
        return q

    def log(self, times: np.ndarray, q_plan: np.ndarray) -> SimLog:
        """The :class:`SimLog` (``q_des``: ``q_plan`` plus the force loop's shift), torques checked against
        the limits the robot was built with."""
        tau_max = np.asarray(self.sim.panda.handles.limits.tau_max, dtype=float)
        return SimLog(times, self.q, q_plan + self.shift, self.tau, tau_max, self.finger, self.env, self.p_WE,
                      self.poses, self.held, self.touches, self.touch_body)


def shift_metrics(times: np.ndarray, q: np.ndarray, q_plan: np.ndarray, shift: np.ndarray) -> dict:
    """How far the force loop moved the arm's set-point from the plan (``metrics['setpoint_shift']``):
    the largest joint shift ``max_rad`` (its 1-based ``joint`` and time ``t``, s), the largest departure
    of the commanded TCP from the planned one, ``max_tcp_m`` (m, at ``tcp_t``), and the simulated arm's
    largest departure from the plan itself, ``to_plan_rad`` (at ``to_plan_joint``, ``to_plan_t``; the
    tracking error is measured to the set-point, plan plus shift). Near a posture that is nearly
    singular along the contact normal a few millimetres of press depth are a tenth of a radian in the
    joints: the TCP figure says what the shift does at the tool."""
    d = np.abs(q - q_plan)
    kd = int(np.argmax(d.max(axis=1)))
    out = {"max_rad": 0.0, "joint": None, "t": None, "max_tcp_m": 0.0, "tcp_t": None,
           "to_plan_rad": float(d[kd].max()), "to_plan_joint": int(np.argmax(d[kd])) + 1, "to_plan_t": float(times[kd])}
    moved = np.flatnonzero(np.any(shift != 0.0, axis=1))
    if moved.size == 0:
        return out
    from tbbf_planner.robot import PandaKinematics

    a = np.abs(shift)
    k = int(np.argmax(a.max(axis=1)))
    kin = PandaKinematics()
    tcp = np.array([np.linalg.norm(kin.fk(q_plan[i] + shift[i])[:3, 3] - kin.fk(q_plan[i])[:3, 3]) for i in moved])
    j = int(np.argmax(tcp))
    out.update(max_rad=float(a[k].max()), joint=int(np.argmax(a[k])) + 1, t=float(times[k]),
               max_tcp_m=float(tcp[j]), tcp_t=float(times[moved[j]]))
    return out


def _start(sim, scene, traj, cfg: SimConfig):
    """A simulator at the trajectory's first sample, objects at their scene poses, welds off; returns
    (simulator, its root context, the plant's context)."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    plant, panda = sim.plant, sim.panda
    simulator = Simulator(sim.diagram)
    simulator.set_target_realtime_rate(cfg.realtime_rate)
    root = simulator.get_mutable_context()
    pc = plant.GetMyMutableContextFromRoot(root)
    q0, dq0, _ = traj.at(float(traj.t[0]))
    panda.set_positions(pc, q0)
    plant.SetVelocities(pc, panda.model_instance, np.r_[dq0, 0.0, 0.0])
    for o in scene.objects:
        plant.SetFreeBodyPose(pc, sim.bodies[o.name], RigidTransform(np.asarray(o.X_WO)))
    for w in (*sim.welds, *sim.sleepers):  # the sleepers' holds go on in _run (Sleepers.start)
        plant.SetConstraintActiveStatus(pc, w.constraint, False)
    if sim.visualizer is not None:
        sim.visualizer.StartRecording(False)
    simulator.Initialize()
    return simulator, root, pc


def _advance(simulator, t: float) -> None:
    """Advance ``simulator`` to ``t`` s (if it is not there yet). A failed Drake assertion inside the step
    (pydrake raises it as ``SystemExit``, e.g. ``SetPositionsAndVelocities`` on a non-finite state)
    becomes a ``RuntimeError`` with the simulated time, so that :func:`simulate` reports it instead of
    the process exiting.
    """
    if t <= simulator.get_context().get_time():
        return
    try:
        simulator.AdvanceTo(t)
    except SystemExit as exc:
        if not str(exc).startswith("Failure at"):  # not a Drake assertion
            raise
        at = float(simulator.get_context().get_time())
        raise RuntimeError(f"Drake stopped the step from t = {at:.3f} s: {exc}") from None


def _run(sim, scene, traj, cfg: SimConfig, progress=None) -> tuple[SimLog, dict]:
    """Run the built diagram ``sim`` over ``traj`` and ``settle_time`` beyond: switch the welds at their
    close and open times, log every ``SimConfig.sample_dt`` (and call ``progress(done, total)``, simulated
    s, if given). Returns the log and the run's metrics.

    Raises:
        RuntimeError: the state ran away (:func:`~tbbf_planner.sim.divergence.find_divergence`: an object
            non-finite or beyond ``max_object_speed`` / ``max_object_spin``, named), or the run passed
            ``max_wall_time``.
    """
    from tbbf_planner.sim.divergence import find_divergence, state_indices
    from tbbf_planner.sim.sleep import Sleepers

    simulator, root, pc = _start(sim, scene, traj, cfg)
    table = sim.plant.GetCollisionGeometriesForBody(sim.plant.world_body())
    sleepers = Sleepers(sim.plant, sim.scene_graph, sim.sleepers, table, cfg.sleep_margin or 0.0)
    sleepers.start(root)
    t_end = float(traj.t[-1]) + cfg.settle_time
    log_dt = cfg.sample_dt
    n = int(math.floor((t_end - traj.t[0]) / log_dt + 1e-9)) + 1
    times = traj.t[0] + log_dt * np.arange(n)
    # switching times: each weld on at its close, off at its open
    switches = sorted([(w.t_close, k, True) for k, w in enumerate(sim.welds)]
                      + [(w.t_open, k, False) for k, w in enumerate(sim.welds) if w.t_open is not None])
    grip = _Grip(sim, pc, cfg.grasp, {o.name: o.spec for o in scene.objects})
    rec = _Recorder(sim, n, root)
    q_plan = np.array(traj.at(np.clip(times, traj.t[0], traj.t[-1]))[0], dtype=float)
    si = 0
    robot_q = np.r_[sim.panda.arm_q_indices, sim.panda.finger_q_indices]
    robot_v = np.r_[sim.panda.arm_v_indices, sim.panda.finger_v_indices]
    object_v = state_indices(sim.bodies)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i, tl in enumerate(times):
        while si < len(switches) and switches[si][0] <= tl + 1e-12:
            ts, k, on = switches[si]
            _advance(simulator, float(ts))
            grip.switch(k, on)
            si += 1
        _advance(simulator, float(tl))
        runaway = find_divergence(sim.plant, pc, sim.bodies, robot_v, robot_q, cfg.max_object_speed,
                                  cfg.max_object_spin, object_v)
        if runaway is not None:  # before anything evaluates the state (Drake may abort on a non-finite one)
            raise RuntimeError(f"the simulation diverged at t = {float(root.get_time()):.3f} s: {runaway}")
        sleepers.update(root)  # wake the resting objects something has come near
        rec.record(i, pc, grip.held)
        if cfg.max_wall_time is not None and time.perf_counter() - t0 > cfg.max_wall_time:
            raise RuntimeError(f"stopped after {cfg.max_wall_time:.0f} s of wall-clock time at simulated "
                               f"t = {tl:.2f} of {times[-1]:.2f} s (SimConfig.max_wall_time)")
        if progress is not None:
            progress(float(tl - times[0]), float(times[-1] - times[0]))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    sim_time = float(times[-1] - times[0])
    # cpu_time: this process's CPU seconds; on a shared machine wall time also counts other jobs' turns
    metrics = {"sim_time": sim_time, "wall_time": wall, "real_time_factor": sim_time / max(wall, 1e-9),
               "cpu_time": cpu, "real_time_factor_cpu": sim_time / max(cpu, 1e-9),
               "time_step": cfg.time_step, "contact_approximation": cfg.contact.approximation,
               "log_dt": log_dt, "weld_snap": grip.snaps, "woken": dict(sleepers.woken),
               "asleep_at_end": sorted(sleepers.asleep), "setpoint_shift": shift_metrics(times, rec.q, q_plan, rec.shift)}
    return rec.log(times, q_plan), metrics
