"""Time-parameterisation of a transferred joint path, therblig by therblig: :func:`retime`.

Rules (one segment = one piece; the arm is at rest at every segment boundary, as in the
demonstrations, whose steps each start and end at rest; the boundaries move to the slowest knot
nearby, :func:`~tbbf_planner.timing.segments.rest_boundaries`):

* **Use** keeps the demonstration's timing (contact tasks depend on speed), divided by the
  problem's ``use_speed_scale``; **Rest** and **Delay** keep their durations. These pieces are a
  clamped cubic spline through the knots at their demonstration times.
* **Grasp** and **Release** are short rest-to-rest approach moves: **Ruckig** plans them as
  time-optimal, jerk-limited state-to-state motions (the open-source build: no intermediate
  waypoints, so the joint path is the synchronised straight line between the two knots). The line
  must pass every knot between them (within ``knot_tolerance``: they hold the segment's keyframes
  and object-relative path) and its TCP keep within ``approach_path_tolerance`` of the planned
  Cartesian piece; otherwise the piece falls back to TOPPRA on the planned path, through every knot.
  The arm then stops for ``gripper_dwell`` s while the gripper closes/opens (the gripper event sits at
  the start of the dwell).
* **Transport Empty/Loaded** are as fast as the limits allow: **TOPPRA** over the planned path with
  joint velocity, acceleration and torque limits (Pinocchio inverse dynamics with the held payload's
  weight as an external wrench), :mod:`tbbf_planner.timing.toppra_piece`.

Every piece is then verified on a 1 kHz resampling (velocity, acceleration, jerk and torque against
the Panda's limits); a piece that exceeds a limit by more than ``tolerance`` is slowed by uniform time
scaling (:mod:`tbbf_planner.timing.verify`). The duration of the TOPPRA transports is cross-checked
with Drake's own ``Toppra`` on the same path and reported.

The parts: :mod:`~tbbf_planner.timing.config` (knobs and result), :mod:`~tbbf_planner.timing.pieces`
(the piece type, holds, demonstration-timed cubics, Ruckig), :mod:`~tbbf_planner.timing.toppra_piece`,
:mod:`~tbbf_planner.timing.verify`, :mod:`~tbbf_planner.timing.segments` (knot ranges, gripper events,
payloads) and :mod:`~tbbf_planner.timing.assemble` (samples, segments and events of the trajectory).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.timing.assemble import (Samples, events_in_time, sample_pieces, segments_in_samples,
                                          use_contact_wrench)
from tbbf_planner.timing.config import TimingConfig, TimingResult, TimingStatus
from tbbf_planner.timing.pieces import Piece, PieceError, demo_timed, dwell_piece, ruckig_piece
from tbbf_planner.timing.segments import events_by_segment, knot_range, payload_wrench, rest_boundaries
from tbbf_planner.timing.toppra_piece import PathCheck, ToppraRetimer
from tbbf_planner.timing.verify import slow_to_limits, verify
from tbbf_planner.trajectory import JointPath, TimedTrajectory

__all__ = ["TimingConfig", "TimingStatus", "TimingResult", "retime"]

logger = logging.getLogger(__name__)

_DEMO_TIMED = {Therblig.USE, Therblig.REST, Therblig.DELAY}
_APPROACH = {Therblig.GRASP, Therblig.RELEASE}


class _SegmentFailed(Exception):
    """A segment's piece could not be planned; the message names the segment."""


@dataclass
class _Plan:
    """The pieces in order, the external wrench on the hand during each, and the notes so far."""

    pieces: list[Piece] = field(default_factory=list)
    wrenches: list[np.ndarray] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    slowed: bool = False  # a Use or Delay piece was slowed below the demonstration's pace

    def add(self, piece: Piece, wrench: np.ndarray) -> None:
        self.pieces.append(piece)
        self.wrenches.append(wrench)


def retime(path: JointPath, *, config: TimingConfig | None = None, kin=None, limits=None,
           payload_masses: dict[str, float] | None = None, path_check: PathCheck | None = None) -> TimingResult:
    """Time-parameterise ``path`` (see the module docstring for the per-therblig rules).

    Args:
        path: the joint knots, their segments and gripper events.
        config: retiming knobs.
        kin: a :class:`tbbf_planner.robot.PandaKinematics` (built when None).
        limits: a :class:`tbbf_planner.robot.PandaLimits` (the kinematics' limits when None).
        payload_masses: kg per object name, for the torque limits while an object is held.
        path_check: optional ``path_check(Q (M, 7), knot (M,)) -> (M,)`` m, a clearance margin
            (negative: too close) of configurations lying in the knot intervals that start at ``knot``
            (:func:`tbbf_planner.pipeline.run_problem` passes the transfer's clearance families). Where
            the cubic of a TOPPRA piece comes closer than its joint-space chord and the margin is
            negative, the interval gets a midpoint knot (:meth:`ToppraRetimer.within_limits`).

    Returns:
        :class:`TimingResult`; a failure is a status with a message, not an exception.
    """
    t_start = time.perf_counter()
    from tbbf_planner._validate import check_type

    check_type(path, JointPath, "path", "a JointPath")
    cfg = config or TimingConfig()
    path.validate()
    if kin is None:
        from tbbf_planner.robot import PandaKinematics

        kin = PandaKinematics()
    lim = limits or kin.limits
    rt = ToppraRetimer(cfg, kin, lim, path_check)
    try:
        plan = _plan_pieces(path, cfg, rt, payload_masses)
    except _SegmentFailed as exc:
        return TimingResult(TimingStatus.FAILED, None, message=str(exc), solve_time=time.perf_counter() - t_start)
    samples = sample_pieces(plan.pieces, cfg.output_rate_hz)
    verification = _verification_table(plan, rt, cfg)
    status = _status(plan, verification)
    tp, dk = _transport_durations(plan.pieces)
    piece_table = _piece_table(plan.pieces, samples)
    W = use_contact_wrench(path, plan.pieces, samples, cfg) if path.wrench_W is not None else None
    traj = TimedTrajectory(t=samples.t, q=samples.q, dq=samples.dq, ddq=samples.ddq, segment=samples.segment,
                           segments=segments_in_samples(path, samples), events=events_in_time(plan.pieces, samples),
                           wrench_W=W, meta={"method": "toppra+ruckig", "config": dict(cfg.__dict__),
                                             "pieces": piece_table}).validate()
    return TimingResult(status, traj, verification, piece_table, samples.duration, dk, tp,
                        time.perf_counter() - t_start, "; ".join(plan.notes))


def _plan_pieces(path: JointPath, cfg: TimingConfig, rt: ToppraRetimer,
                 payload_masses: dict[str, float] | None) -> _Plan:
    """Each segment's piece, verified and slowed to the limits, and a gripper dwell after each segment
    that ends with a gripper event (or is a Grasp or Release before the last segment).

    Raises:
        _SegmentFailed: a piece could not be planned.
    """
    plan = _Plan()
    event_after = events_by_segment(path)
    bounds = rest_boundaries(path, cfg.boundary_window, rt.kin, cfg.contact_force_min)
    held: str | None = None
    for i, seg in enumerate(path.segments):
        a, b = knot_range(path, bounds, i)
        w = payload_wrench(payload_masses, held)
        try:
            piece = _segment_piece(path, i, a, b, w, cfg, rt)
        except (PieceError, ValueError, RuntimeError) as exc:  # toppra/ruckig raise plain errors
            raise _SegmentFailed(f"segment {i} ({seg.therblig.code}): {exc}") from exc
        _slow_piece(plan, piece, w, i, cfg, rt)
        piece.demo_span = float(path.t_demo[b] - path.t_demo[a])
        piece.knots = (a, b)
        plan.add(piece, w)
        if i in event_after or (i + 1 < len(path.segments) and seg.therblig in _APPROACH):
            ev = event_after.get(i)
            plan.add(dwell_piece(seg, i, path.q[b], cfg.gripper_dwell, ev), w)
            if ev is not None:
                held = ev.obj if ev.action == "close" else None
    return plan


def _segment_piece(path: JointPath, i: int, a: int, b: int, w: np.ndarray, cfg: TimingConfig,
                   rt: ToppraRetimer) -> Piece:
    """The piece of segment ``i`` over the knots ``a..b`` by its therblig's rule, with ``w`` the external
    wrench on the hand (a held payload's weight)."""
    seg = path.segments[i]
    q = path.q[a:b + 1]
    t_knots = path.t_demo[a:b + 1]
    if seg.therblig in _DEMO_TIMED:
        scale = cfg.use_speed_scale if seg.therblig is Therblig.USE else 1.0
        f, T = demo_timed(q, t_knots, scale)
        return Piece(seg, i, "demo-timing", T, f)
    if seg.therblig in _APPROACH:
        return _approach_piece(seg, i, q, t_knots, a, w, cfg, rt)
    f, T = rt.toppra(q, 1.0, w, t_knots, a)
    piece = Piece(seg, i, "toppra", T, f)
    if cfg.cross_check_drake:
        piece.drake_duration = rt.drake_toppra(q, 1.0, t_knots, a)
    return piece


def _approach_piece(seg: Segment, i: int, q: np.ndarray, t_knots: np.ndarray, a: int, w: np.ndarray,
                    cfg: TimingConfig, rt: ToppraRetimer) -> Piece:
    """A Grasp or Release: Ruckig's straight joint line, or TOPPRA on the planned knots (more than two)
    where the line misses one of the knots between its ends by more than ``knot_tolerance`` (joint
    space) or its TCP strays more than ``approach_path_tolerance`` from the planned TCP path. The knots
    of a Grasp or Release carry its keyframes and object-relative path, solved to their tolerances: a
    line that passes near them, not through them, breaks those tolerances."""
    vscale = cfg.approach_speed_fraction
    f, T = ruckig_piece(q[0], q[-1], rt.plan.dq * vscale, rt.plan.ddq, rt.plan.dddq)
    if q.shape[0] > 2:
        miss = _knot_miss(f(np.linspace(0, T, 201))[0], q[1:-1])
        if miss > cfg.knot_tolerance:
            f, T = rt.toppra(q, vscale, w, t_knots, a)
            return Piece(seg, i, "toppra", T, f, note=f"Ruckig line missed a knot by {miss:.2g} rad")
    ts = np.linspace(0, T, 25)
    X_lin = rt.kin.fk_batch(f(ts)[0])
    X_plan = rt.kin.fk_batch(q)
    dev = max(float(np.min(np.linalg.norm(X_plan[:, :3, 3] - p, axis=1))) for p in X_lin[:, :3, 3])
    if dev > cfg.approach_path_tolerance and q.shape[0] > 2:
        f, T = rt.toppra(q, vscale, w, t_knots, a)
        return Piece(seg, i, "toppra", T, f, note=f"Ruckig line deviated {dev * 1e3:.1f} mm")
    return Piece(seg, i, "ruckig", T, f)


def _knot_miss(Q: np.ndarray, knots: np.ndarray) -> float:
    """rad, the largest distance (joint space, Euclidean) from a knot of ``knots`` (k, 7) to the polyline
    through the samples ``Q`` (M, 7) of a piece."""
    if knots.shape[0] == 0:
        return 0.0
    A, D = Q[:-1], np.diff(Q, axis=0)  # (M-1, 7)
    dd = np.maximum((D * D).sum(axis=1), 1e-300)
    u = np.clip(((knots[:, None, :] - A[None]) * D[None]).sum(axis=2) / dd[None], 0.0, 1.0)  # (k, M-1)
    d = np.linalg.norm(knots[:, None, :] - (A[None] + u[..., None] * D[None]), axis=2)
    return float(d.min(axis=1).max())


def _slow_piece(plan: _Plan, piece: Piece, w: np.ndarray, i: int, cfg: TimingConfig, rt: ToppraRetimer) -> None:
    """Slow ``piece`` to the limits (:func:`slow_to_limits`) and note it: a slowed Use or Delay piece
    (Rest pieces may be stretched freely) marks the plan slowed, and a piece slowed more than
    ``slowdown_warning`` is named with the limit family that drove it."""
    seg = piece.seg
    r, scales = slow_to_limits(piece, w, rt.kin, rt.lim, cfg)
    if seg.therblig in _DEMO_TIMED and seg.therblig is not Therblig.REST:
        for scale in scales:
            plan.slowed = True
            plan.notes.append(f"segment {i} ({seg.therblig.code}) slowed by {scale:.2f}x to respect limits")
    if piece.scale > cfg.slowdown_warning:
        fam = max((k for k in r if k != "position"), key=lambda k: r[k] / getattr(cfg, f"{k}_fraction"))
        plan.notes.append(f"segment {i} ({seg.therblig.code}) {piece.method} piece slowed {piece.scale:.1f}x "
                          f"by the 1 kHz check ({fam} limit): its path bends sharply between knots")
        logger.warning(plan.notes[-1])


def _verification_table(plan: _Plan, rt: ToppraRetimer, cfg: TimingConfig) -> list[dict[str, Any]]:
    """One row per moving piece (dwells excluded) and limit family: the largest use of the limit at
    ``verify_rate_hz`` and whether it is within ``tolerance``."""
    rows = []
    for p, w in zip(plan.pieces, plan.wrenches):
        if p.method == "gripper-dwell":
            continue
        r = verify(p, w, rt.kin, rt.lim, cfg.verify_rate_hz)
        for fam, ratio in r.items():
            rows.append({"segment": p.segment, "therblig": p.seg.therblig.code, "family": fam,
                         "max_ratio": ratio, "satisfied": ratio <= 1.0 + cfg.tolerance})
    return rows


def _status(plan: _Plan, verification: list[dict[str, Any]]) -> TimingStatus:
    """FAILED where a limit is still exceeded (noted), else LIMITS_SLOWED or OK."""
    status = TimingStatus.LIMITS_SLOWED if plan.slowed else TimingStatus.OK
    if any(not v["satisfied"] and v["family"] != "torque" for v in verification):
        status = TimingStatus.FAILED
        plan.notes.append("a kinematic limit is still exceeded after retiming")
    if any(not v["satisfied"] and v["family"] == "torque" for v in verification):
        status = TimingStatus.FAILED
        plan.notes.append("a joint torque limit is exceeded (payload or dynamics too demanding)")
    return status


def _transport_durations(pieces: list[Piece]) -> tuple[float | None, float | None]:
    """``(this TOPPRA, Drake's Toppra)`` s summed over the transport pieces (before the verification's
    slow-down); None where there are none, Drake's also where a cross-check is missing."""
    transports = [p for p in pieces if p.method == "toppra" and p.seg.therblig not in _APPROACH]
    tp = sum(p.duration for p in transports) if transports else None
    dk = None
    if transports and all(p.drake_duration is not None for p in transports):
        dk = sum(p.drake_duration for p in transports)
    return tp, dk


def _piece_table(pieces: list[Piece], samples: Samples) -> list[dict[str, Any]]:
    """One row per piece (:attr:`TimingResult.pieces`)."""
    return [{"segment": p.segment, "therblig": p.seg.therblig.code, "method": p.method,
             "start_s": samples.starts[j], "duration_s": p.duration * p.scale, "slowdown": p.scale,
             "drake_toppra_s": p.drake_duration, "demo_span_s": p.demo_span, "note": p.note}
            for j, p in enumerate(pieces)]
