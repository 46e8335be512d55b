"""What a simulated run produced (:class:`SimLog`) and how it fared (:class:`SimReport`).

:func:`evaluate` checks a :class:`~tbbf_planner.sim.criteria.SuccessCriteria` on a :class:`SimLog` and
gives one :class:`CriterionResult` per criterion (value, threshold, passed) and one
:class:`SegmentReport` per therblig segment of the trajectory.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.sim.criteria import SuccessCriteria
from tbbf_planner.sim.effects import effect_results

__all__ = ["SimStatus", "CriterionResult", "SegmentReport", "ContactEvent", "SimLog", "SimReport", "evaluate"]


class SimStatus(enum.StrEnum):
    """Outcome of :func:`tbbf_planner.sim.simulate`."""

    SUCCESS = "success"      #: every criterion passed
    FAILED = "failed"        #: the simulation ran; at least one criterion failed (see the criteria)
    SIM_ERROR = "sim_error"  #: the simulation could not be built or run (see ``diagnosis``)


@dataclass(frozen=True)
class CriterionResult:
    """One checked criterion: ``passed`` iff ``value`` satisfies ``threshold`` in the sense of ``sense``
    (``"<="``, ``">="`` or ``"=="``). ``segment`` is the trajectory segment it refers to (None for the whole run)."""

    name: str
    value: float
    threshold: float
    passed: bool
    unit: str = ""
    sense: str = "<="
    segment: int | None = None
    therblig: str | None = None
    detail: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "value": _num(self.value), "threshold": _num(self.threshold),
                "passed": bool(self.passed), "unit": self.unit, "sense": self.sense, "segment": self.segment,
                "therblig": self.therblig, "detail": self.detail}


@dataclass(frozen=True)
class ContactEvent:
    """First contact of the robot (``robot_body``; a held object's name if it was the held object)
    with an untouchable object ``obj``, at time ``t`` s, with force ``force`` N (the largest over the
    run in ``max_force``)."""

    obj: str
    t: float
    robot_body: str
    force: float
    max_force: float
    segment: int | None = None

    def to_dict(self) -> dict:
        return {"object": self.obj, "t": self.t, "robot_body": self.robot_body, "force": self.force,
                "max_force": self.max_force, "segment": self.segment}


@dataclass(frozen=True)
class SegmentReport:
    """Per-therblig summary of a segment ``[t_start, t_stop)`` s of the trajectory."""

    index: int
    therblig: str
    obj: str | None
    t_start: float
    t_stop: float
    max_tracking_error: float
    max_torque_ratio: float
    max_env_force: float
    touched: tuple[str, ...] = ()
    passed: bool = True

    def to_dict(self) -> dict:
        return {"index": self.index, "therblig": self.therblig, "object": self.obj, "t_start": self.t_start,
                "t_stop": self.t_stop, "max_tracking_error": _num(self.max_tracking_error),
                "max_torque_ratio": _num(self.max_torque_ratio), "max_env_force": _num(self.max_env_force),
                "touched": list(self.touched), "passed": self.passed}


@dataclass(frozen=True, eq=False)
class SimLog:
    """Signals logged every ``log_dt`` (K samples).

    Attributes:
        t: ``(K,)`` s. q, q_des: ``(K, 7)`` rad (simulated and commanded arm joints).
        tau: ``(K, 7)`` N·m, the arm torques the actuators applied (the plant's net actuation: inverse
            dynamics, contact feed-forward and the joint impedance).
        tau_max: ``(7,)`` N·m, the limits the torques are checked against.
        finger: ``(K, 2)`` m, finger openings.
        env_force: ``(K,)`` N, magnitude of the net contact force on the hand and held objects from
            everything else (table, other objects).
        p_WE: ``(K, 3)`` m, simulated TCP position.
        object_poses: name -> ``(K, 4, 4)`` poses X_WO.
        held: ``(K,)`` str, the held object ("" when none).
        touches: name -> ``(K,)`` N, contact force of the robot / a held object on that object.
        touch_body: name -> ``(K,)`` str, the robot body (or held object) in that contact.
    """

    t: np.ndarray
    q: np.ndarray
    q_des: np.ndarray
    tau: np.ndarray
    tau_max: np.ndarray
    finger: np.ndarray
    env_force: np.ndarray
    p_WE: np.ndarray
    object_poses: dict[str, np.ndarray]
    held: np.ndarray
    touches: dict[str, np.ndarray]
    touch_body: dict[str, np.ndarray]

    @property
    def tracking_error(self) -> np.ndarray:
        """``(K,)`` rad, ``max_j |q_j - q_des_j|``."""
        return np.abs(self.q - self.q_des).max(axis=1)

    @property
    def torque_ratio(self) -> np.ndarray:
        """``(K,)``, ``max_j |tau_j| / tau_max_j``."""
        return (np.abs(self.tau) / self.tau_max).max(axis=1)

    def save_npz(self, path: str | Path) -> Path:
        import io

        from tbbf_planner.io import atomic_write_bytes

        arrays = {"t": self.t, "q": self.q, "q_des": self.q_des, "tau": self.tau, "tau_max": self.tau_max,
                  "finger": self.finger, "env_force": self.env_force, "p_WE": self.p_WE}
        for k, v in self.object_poses.items():
            arrays[f"pose__{k}"] = v
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return atomic_write_bytes(path, buf.getvalue())


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class SimReport:
    """Result of a simulation check.

    Attributes:
        status: :class:`SimStatus`.
        criteria: one :class:`CriterionResult` per checked criterion.
        segments: one :class:`SegmentReport` per therblig segment.
        contacts: first contacts with untouchable objects.
        diagnosis: one line per failed criterion, or the error for SIM_ERROR.
        metrics: figures of the run (sim_time, wall_time, real_time_factor, time_step, weld_snap, ...).
        log: the logged signals (not part of ``to_dict``; absent for SIM_ERROR before the run).
        html: path of the replay written, if any.
    """

    status: SimStatus
    criteria: tuple[CriterionResult, ...] = ()
    segments: tuple[SegmentReport, ...] = ()
    contacts: tuple[ContactEvent, ...] = ()
    diagnosis: tuple[str, ...] = ()
    metrics: dict[str, Any] = field(default_factory=dict)
    log: SimLog | None = None
    html: str | None = None

    @property
    def ok(self) -> bool:
        return self.status is SimStatus.SUCCESS

    def criterion(self, name: str) -> CriterionResult:
        for c in self.criteria:
            if c.name == name:
                return c
        raise KeyError(f"no criterion {name!r}; have {[c.name for c in self.criteria]}")

    def failed(self) -> list[CriterionResult]:
        return [c for c in self.criteria if not c.passed]

    def to_dict(self) -> dict:
        return {"format": "tbbf.sim_report", "version": 1, "status": self.status.value,
                "criteria": [c.to_dict() for c in self.criteria], "segments": [s.to_dict() for s in self.segments],
                "contacts": [c.to_dict() for c in self.contacts], "diagnosis": list(self.diagnosis),
                "metrics": self.metrics, "html": self.html}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def save(self, path: str | Path, *, overwrite: bool = True) -> Path:
        """Write :meth:`to_dict` as JSON, atomically."""
        from tbbf_planner.io import atomic_write_bytes

        return atomic_write_bytes(path, (self.to_json() + "\n").encode(), overwrite=overwrite)


# ------------------------------------------------------------------------------------------ evaluation
#: per trajectory segment ``(index, therblig code, object, t_start, t_stop)`` in s.
SegTimes = list[tuple[int, str, str | None, float, float]]


def _angle_deg(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _segment_of(t: float, seg_times: SegTimes) -> int | None:
    for i, _th, _o, a, b in seg_times:
        if a <= t < b:
            return i
    return seg_times[-1][0] if seg_times and t >= seg_times[-1][4] else None


def evaluate(criteria: SuccessCriteria, log: SimLog, seg_times: SegTimes, metrics: dict[str, Any]) -> SimReport:
    """Check ``criteria`` on ``log``.

    Args:
        seg_times: per trajectory segment ``(index, therblig code, object, t_start, t_stop)`` in s.
        metrics: figures of the run, copied into the report.

    Returns:
        The :class:`SimReport`: the criteria in the order final poses, Use bands, task effects and
        placements (:func:`~tbbf_planner.sim.effects.effect_results`), untouchable objects,
        tracking, torques; SUCCESS iff all of them passed.
    """
    seg_of = np.array([-1 if (s := _segment_of(float(x), seg_times)) is None else s for x in log.t])

    def seg_info(k: int) -> tuple[int | None, str | None]:
        s = int(seg_of[k])
        if s < 0:
            return None, None
        return s, next(th for i, th, *_ in seg_times if i == s)

    results = _final_pose_results(criteria, log)
    results += use_step_results(criteria)
    results += _use_band_results(criteria, log, seg_times)
    results += effect_results(criteria, log)
    contacts, untouched = _untouched_results(criteria, log, seg_info)
    results += untouched
    results += _undisturbed_results(criteria, log, seg_info)
    results += _tracking_and_torque_results(criteria, log, seg_info)
    segments = _segment_reports(log, seg_times, seg_of, results, contacts)
    diagnosis = _diagnosis(results)
    status = SimStatus.SUCCESS if not diagnosis else SimStatus.FAILED
    return SimReport(status, tuple(results), tuple(segments), tuple(contacts), tuple(diagnosis), dict(metrics), log)


def _final_pose_results(criteria: SuccessCriteria, log: SimLog) -> list[CriterionResult]:
    """Position and orientation of each target object's last logged pose against its target."""
    results = []
    for tp in criteria.targets:
        X = log.object_poses[tp.obj][-1]
        dp = float(np.linalg.norm(X[:3, 3] - tp.X_WO[:3, 3]))
        da = _angle_deg(tp.X_WO[:3, :3].T @ X[:3, :3])
        where = f"ended at {np.round(X[:3, 3], 4).tolist()} m, target {np.round(tp.X_WO[:3, 3], 4).tolist()} m"
        results.append(CriterionResult(f"final_position[{tp.obj}]", dp, tp.position_tol, dp <= tp.position_tol,
                                        "m", detail=where))
        results.append(CriterionResult(f"final_orientation[{tp.obj}]", da, tp.angle_tol_deg,
                                        da <= tp.angle_tol_deg, "deg"))
    return results


def use_step_results(criteria: SuccessCriteria) -> list[CriterionResult]:
    """``use_steps``: the trajectory has as many Use segments as the task's script has Use steps and the
    demonstration's effects have Uses, where it has them (the criteria's ``meta``, :func:`~tbbf_planner.sim.task_criteria.criteria_for_task`); otherwise its force
    bands could not be matched to the steps, and the run cannot be judged a success. None where the
    criteria do not come from a task's script."""
    m = criteria.meta or {}
    if "use_steps" not in m or "use_segments" not in m:
        return []
    n_steps, n_segs = int(m["use_steps"]), int(m["use_segments"])
    n_demo = int(m.get("demo_uses", n_steps))
    ok = n_steps == n_segs == n_demo
    detail = ("" if ok else f"the trajectory has {n_segs} Use segments, the task {n_steps} Use steps and its "
                            f"demonstration {n_demo} Uses: the force bands and effects cannot be matched to the "
                            "steps (a Use split or merged by the segmentation?)")
    return [CriterionResult("use_steps", float(n_segs), float(n_steps), ok, "segments", "==", detail=detail)]


def _use_band_results(criteria: SuccessCriteria, log: SimLog, seg_times: SegTimes) -> list[CriterionResult]:
    """Per Use band: the contact force in the band (its peak for a press, else the fraction of samples),
    and the TCP's path relative to the object where the band has one."""
    results = []
    t = log.t
    for i, b in enumerate(criteria.use_bands):
        m = (t >= b.t_start) & (t < b.t_stop)
        seg = b.segment if b.segment is not None else _segment_of(0.5 * (b.t_start + b.t_stop), seg_times)
        if not m.any():
            results.append(CriterionResult(f"use_force[{i}]", 0.0, b.min_fraction, False, "fraction", ">=", seg, "U",
                                           "no logged samples in the interval"))
            continue
        f = log.touches.get(b.obj, np.zeros(t.size))[m] if b.on_object else log.env_force[m]
        on = f" on {b.obj}" if b.on_object else ""
        if b.peak:  # a press: its peak must reach the band, and not exceed it
            fp = float(f.max())
            span = f"over [{b.t_start:.2f}, {b.t_stop:.2f}) s; force{on} mean {f.mean():.2f} N, max {fp:.2f} N"
            results.append(CriterionResult(f"use_force[{i}]", fp, b.force_lo, fp >= b.force_lo, "N", ">=", seg, "U",
                                           f"peak force vs band [{b.force_lo:g}, {b.force_hi:g}] N {span}"))
            results.append(CriterionResult(f"use_force_max[{i}]", fp, b.force_hi, fp <= b.force_hi, "N", "<=", seg,
                                           "U", f"peak force vs band [{b.force_lo:g}, {b.force_hi:g}] N {span}"))
        else:
            results.append(_band_fraction(i, b, t[m], f, seg, on))
        if b.path_t is not None:
            X_WO = log.object_poses[b.obj][m]
            p_WE = log.p_WE[m]
            p_OE = np.einsum("kji,kj->ki", X_WO[:, :3, :3], p_WE - X_WO[:, :3, 3])
            ref = np.stack([np.interp(t[m], b.path_t, b.path_p_OE[:, j]) for j in range(3)], axis=1)
            dev = float(np.linalg.norm(p_OE - ref, axis=1).max())
            results.append(CriterionResult(f"tool_path[{i}]", dev, b.path_tol, dev <= b.path_tol, "m", "<=", seg, "U",
                                           f"TCP relative to {b.obj}"))
    return results


def _band_fraction(i: int, b, t: np.ndarray, f: np.ndarray, seg: int | None, on: str) -> CriterionResult:
    """``use_force[i]`` of a sustained band on its interval's samples (times ``t``, forces ``f``): the share
    in band of the samples judged where the plan presses (``UseBand.pressed`` less each stroke's ends; all
    samples without spans), the samples by which the pressed share falls short of ``1 - max_skip`` of the
    interval counting as out of band (:class:`~tbbf_planner.sim.criteria.UseBand`)."""
    inb = (f >= b.force_lo) & (f <= b.force_hi)
    band = f"band [{b.force_lo:g}, {b.force_hi:g}] N over [{b.t_start:.2f}, {b.t_stop:.2f}) s"
    if b.pressed is None:
        frac = float(np.mean(inb))
        detail = f"{band}; force{on} mean {f.mean():.2f} N, min {f.min():.2f} N, max {f.max():.2f} N"
    else:
        n, n_p = int(t.size), int(b.pressed_mask(t).sum())
        j = b.pressed_mask(t, judged=True)
        short = max(math.ceil((1.0 - b.max_skip) * n - 1e-9) - n_p, 0)
        frac = float(np.count_nonzero(inb & j)) / max(int(j.sum()) + short, 1)
        fj = f[j] if j.any() else np.zeros(1)
        detail = (f"{band}, where the plan presses: {n_p} of {n} samples (left out {1 - n_p / n:.1%}, at most "
                  f"{b.max_skip:.1%}{f'; {short} more count as out of band' if short else ''}), {int(j.sum())} "
                  f"judged without the strokes' ends; force{on} there mean {fj.mean():.2f} N, min {fj.min():.2f} "
                  f"N, max {fj.max():.2f} N")
    return CriterionResult(f"use_force[{i}]", frac, b.min_fraction, frac >= b.min_fraction, "fraction", ">=", seg,
                           "U", f"{detail}; margin {frac - b.min_fraction:+.3f}")


def _untouched_results(criteria: SuccessCriteria, log: SimLog, seg_info
                       ) -> tuple[list[ContactEvent], list[CriterionResult]]:
    """Per untouchable object: its largest contact force from the robot side, and the first contact
    above ``touch_force_min``."""
    contacts: list[ContactEvent] = []
    results = []
    t = log.t
    for name in criteria.untouchable:
        f = log.touches.get(name)
        hit = np.flatnonzero(f > criteria.touch_force_min) if f is not None else np.zeros(0, int)
        fmax = float(f.max()) if f is not None and f.size else 0.0
        if hit.size:
            k = int(hit[0])
            s, th = seg_info(k)
            body = str(log.touch_body[name][k])
            contacts.append(ContactEvent(name, float(t[k]), body, float(f[k]), fmax, s))
            results.append(CriterionResult(f"untouched[{name}]", fmax, criteria.touch_force_min, False, "N", "<=", s,
                                           th, f"touched by {body} at t = {t[k]:.2f} s"))
        else:
            results.append(CriterionResult(f"untouched[{name}]", fmax, criteria.touch_force_min, True, "N"))
    return contacts, results


def _undisturbed_results(criteria: SuccessCriteria, log: SimLog, seg_info) -> list[CriterionResult]:
    """Per untouchable object with a logged pose: its largest displacement from its first logged pose
    against ``max_disturbance`` (and its largest turn against ``max_disturbance_angle``), with the sample
    where it first went beyond either."""
    results = []
    for name in criteria.untouchable:
        X = log.object_poses.get(name)
        if X is None or len(X) == 0:
            continue
        X = np.asarray(X, float)
        d = np.linalg.norm(X[:, :3, 3] - X[0, :3, 3], axis=1)
        R = np.einsum("ji,kjl->kil", X[0, :3, :3], X[:, :3, :3])
        ang = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        out = (d > criteria.max_disturbance) | (ang > criteria.max_disturbance_angle)
        k = int(np.argmax(d))
        detail = f"moved up to {1e3 * d[k]:.1f} mm (t = {log.t[k]:.2f} s), turned up to {np.degrees(ang.max()):.1f} deg"
        if out.any():
            j = int(np.flatnonzero(out)[0])
            s, th = seg_info(j)
            results.append(CriterionResult(f"undisturbed[{name}]", float(d.max()), criteria.max_disturbance, False,
                                           "m", "<=", s, th, f"knocked at t = {log.t[j]:.2f} s: {detail}"))
        else:
            results.append(CriterionResult(f"undisturbed[{name}]", float(d.max()), criteria.max_disturbance, True,
                                           "m", "<=", detail=detail))
    return results


def _tracking_and_torque_results(criteria: SuccessCriteria, log: SimLog, seg_info) -> list[CriterionResult]:
    """The worst tracking error and torque ratio (against ``log.tau_max``), with their sample's segment."""
    t, err, ratio = log.t, log.tracking_error, log.torque_ratio
    k = int(np.argmax(err))
    s, th = seg_info(k)
    joint = int(np.argmax(np.abs(log.q[k] - log.q_des[k]))) + 1
    tracking = CriterionResult("tracking_error", float(err[k]), criteria.max_tracking_error,
                               bool(err[k] <= criteria.max_tracking_error), "rad", "<=", s, th,
                               f"worst at t = {t[k]:.2f} s, joint {joint}")
    k = int(np.argmax(ratio))
    s, th = seg_info(k)
    joint = int(np.argmax(np.abs(log.tau[k]) / log.tau_max)) + 1
    torque = CriterionResult("joint_torque", float(ratio[k]), criteria.torque_ratio_max,
                             bool(ratio[k] <= criteria.torque_ratio_max), "ratio of tau_max", "<=", s, th,
                             f"worst at t = {t[k]:.2f} s, joint {joint}")
    return [tracking, torque]


def _segment_reports(log: SimLog, seg_times: SegTimes, seg_of: np.ndarray, results: list[CriterionResult],
                     contacts: list[ContactEvent]) -> list[SegmentReport]:
    """One :class:`SegmentReport` per segment: its worst figures, who it touched, whether it passed."""
    t, err, ratio = log.t, log.tracking_error, log.torque_ratio
    segments = []
    failed_segs = {c.segment for c in results if not c.passed and c.segment is not None}
    for i, th, obj, a, b in seg_times:
        m = seg_of == i
        if not m.any():
            m = (t >= a) & (t <= b)
        touched = tuple(sorted({c.obj for c in contacts if c.segment == i}))
        segments.append(SegmentReport(
            i, th, obj, float(a), float(b),
            float(err[m].max()) if m.any() else 0.0, float(ratio[m].max()) if m.any() else 0.0,
            float(log.env_force[m].max()) if m.any() else 0.0, touched, i not in failed_segs))
    return segments


def _diagnosis(results: list[CriterionResult]) -> list[str]:
    """One line per failed criterion."""
    diagnosis = []
    for c in results:
        if not c.passed:
            where = f" (segment {c.segment} {c.therblig})" if c.segment is not None else ""
            diagnosis.append(f"{c.name}{where}: {c.value:.4g} {c.unit} vs {c.sense} {c.threshold:g}"
                             + (f"; {c.detail}" if c.detail else ""))
    return diagnosis
