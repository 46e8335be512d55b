"""What the baselines share: the outcome of a baseline's planning, inverse kinematics along its poses with
a per-segment verdict, and the joint path the downstream stages take.

A baseline's path is laid on the knots of the problem's retargeting plan
(:func:`tbbf_planner.transfer.retarget.build_plan`: the same demonstration frames, segments and gripper
events as the planner's path) and carries the same plan record (``meta["plan"]``,
:func:`tbbf_planner.transfer.evaluator.plan_meta`), so the retiming's clearance check and the constraint
report on the timed trajectory rebuild the transfer's constraint families for it exactly as for the
planner's path. Its joint values are the baseline's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.trajectory import GripperEvent, JointPath

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem
    from tbbf_planner.transfer.retarget import Plan

__all__ = ["BaselineOutcome", "IKFollow", "frame_poses", "follow_by_ik", "knot_path", "MAX_JOINT_STEP"]

#: rad, the largest joint change between two consecutive poses that inverse kinematics may make and
#: still count as following the path (a larger one is a jump to another IK branch). The poses are 0.1 s
#: of demonstration apart; near a wrist singularity IK can make steps of 0.5-0.6 rad and still reach
#: the pose (the transfer benchmark's baselines use the same 1-rad bound)
MAX_JOINT_STEP = 1.0


@dataclass(frozen=True, eq=False)
class BaselineOutcome:
    """What a baseline's planning gave.

    Attributes:
        method: the baseline's name (:data:`tbbf_planner.baselines.METHODS`).
        ok: a joint path was found that follows every pose within tolerance.
        path: the joint path on the plan's knots (also for a failed plan: the best attempt, for
            inspection; None where planning stopped before inverse kinematics).
        message: one line saying what happened.
        failed_segments: per segment that inverse kinematics could not follow, ``{"index", "therblig",
            "object", "frame", "position_error_m", "rotation_error_rad", "joint_step_rad"}`` (its worst
            pose; ``frame``: its demonstration frame, for the state machine its knot).
        stats: figures of the planning (times in s, knots, worst errors).
    """

    method: str
    ok: bool
    path: JointPath | None
    message: str
    failed_segments: list[dict] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class IKFollow:
    """Inverse kinematics along a pose sequence: ``q (N, 7)``, per pose its position error (m), rotation
    error (rad), joint step from the previous pose (rad) and whether it is within tolerance."""

    q: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    joint_step: np.ndarray
    ok: np.ndarray


def follow_by_ik(kin: PandaKinematics, X: np.ndarray, q0: np.ndarray, *, position_tol: float,
                 rotation_tol: float, max_joint_step: float = MAX_JOINT_STEP) -> IKFollow:
    """Inverse kinematics pose by pose along ``X (N, 4, 4)``, each seeded with the previous solution
    (the first with ``q0``), no optimisation (:meth:`PandaKinematics.ik_track`). A pose is followed when
    it is reached within ``position_tol`` m and ``rotation_tol`` rad without a joint step over
    ``max_joint_step`` rad; IK stops at the first pose it misses (every later one counts as missed)."""
    r = kin.ik_track(np.asarray(X, float), np.asarray(q0, float), position_tol=1e-4, rotation_tol=1e-3,
                     max_joint_step=max_joint_step, stop_on_failure=True)
    Q = np.asarray(r.q, float)
    step = np.r_[float(np.abs(Q[0] - q0).max()), np.abs(np.diff(Q, axis=0)).max(axis=1)] if len(Q) else np.zeros(0)
    pe, re = np.asarray(r.position_error, float), np.asarray(r.rotation_error, float)
    ok = (pe <= position_tol) & (re <= rotation_tol) & (step <= max_joint_step)
    if not ok.all():  # the poses after the first one missed were not tried (the seed is lost there)
        ok[int(np.argmin(ok)):] = False
    return IKFollow(Q, pe, re, step, ok)


@dataclass(frozen=True, eq=False)
class FramePoses:
    """The demonstration mapped frame by frame: per demonstration frame, its segment ``seg (F,)``, the
    transform ``T (F, 4, 4)`` that applies and the mapped TCP pose ``X (F, 4, 4)``; ``segments``: the
    problem's segments (frames)."""

    seg: np.ndarray
    T: np.ndarray
    X: np.ndarray
    segments: tuple


def frame_poses(problem: TransferProblem) -> FramePoses:
    """Every demonstration frame's TCP pose mapped by the transform of the object its segment acts on
    (:func:`tbbf_planner.transfer.retarget.build_plan`'s frames and transforms, with every frame of a
    moving segment a knot; a Rest or Delay, whose transform is constant, takes it from its knots); a
    Transport blends the two mapped poses of its ends' frames."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from tbbf_planner.geometry import pose_inv
    from tbbf_planner.transfer.problem import KnotConfig
    from tbbf_planner.transfer.retarget import TRANSPORT, build_plan

    demo = problem.demo
    plan = build_plan(replace(problem, knots=KnotConfig(stride=1, contact_stride=1)))
    f = np.arange(demo.n_frames)
    k = np.clip(np.searchsorted(plan.frames, f, side="right") - 1, 0, plan.n - 1)
    Xd = np.tile(np.eye(4), (demo.n_frames, 1, 1))
    Xd[:, :3, 3] = demo.p_WE
    Xd[:, :3, :3] = Rotation.from_rotvec(demo.rvec_WE).as_matrix()
    T = plan.T[k]
    X = T @ Xd
    for s in problem.segments:
        if s.therblig not in TRANSPORT or s.stop - s.start < 2:
            continue
        # a transport goes from the demonstration mapped into the frame it starts in to the demonstration
        # mapped into its destination's: the two mapped poses blended (smoothstep), not the transforms
        # (blending a transform's heading and translation apart swings the hand out on an arc)
        Ta, Tb = T[s.start].copy(), T[s.stop - 1].copy()
        for f in range(s.start, s.stop):
            u = (f - s.start) / (s.stop - 1 - s.start)
            w = u * u * (3.0 - 2.0 * u)
            A, B = Ta @ Xd[f], Tb @ Xd[f]
            rv = Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).as_rotvec()
            X[f, :3, :3] = A[:3, :3] @ Rotation.from_rotvec(w * rv).as_matrix()
            X[f, :3, 3] = (1.0 - w) * A[:3, 3] + w * B[:3, 3]
            T[f] = X[f] @ pose_inv(Xd[f])
    return FramePoses(plan.seg[k], T, X, tuple(problem.segments))


def failed_segments(segments, seg_of_row: np.ndarray, fol: IKFollow, frame_of_row: np.ndarray) -> list[dict]:
    """The segment (of ``segments``, therblig segments) where ``fol`` first missed a pose, with that pose
    (an empty list: every pose followed): row ``r`` of ``fol`` belongs to segment ``seg_of_row[r]`` and
    demonstration frame (or, for poses of the baseline's own, its knot) ``frame_of_row[r]``."""
    seg_of_row = np.asarray(seg_of_row, int)
    out = []
    bad = np.flatnonzero(~fol.ok)
    if bad.size:  # IK stops at the first pose it misses: that pose's segment is the one that failed
        r = int(bad[0])
        i = int(seg_of_row[r])
        s = segments[i]
        out.append({"index": i, "therblig": s.therblig.code, "object": s.obj, "frame": int(frame_of_row[r]),
                    "position_error_m": float(fol.position_error[r]),
                    "rotation_error_rad": float(fol.rotation_error[r]), "joint_step_rad": float(fol.joint_step[r])})
    return out


def failure_message(method: str, failed: list[dict]) -> str:
    """One line naming the segments inverse kinematics could not follow."""
    parts = [f"{f['index']} {f['therblig']}({f['object'] or '-'}) at frame {f['frame']}: "
             f"{1e3 * f['position_error_m']:.1f} mm, {f['rotation_error_rad']:.3f} rad, step "
             f"{f['joint_step_rad']:.2f} rad" for f in failed]
    return f"{method}: inverse kinematics could not follow segment(s) " + "; ".join(parts)


def knot_path(problem: TransferProblem, plan: Plan, Q: np.ndarray, method: str, *,
              t_knots: np.ndarray | None = None, wrench_W: np.ndarray | None = None,
              extra_meta: dict | None = None) -> JointPath:
    """The joint path of a baseline: joint values ``Q (N, 7)`` on the knots of ``plan``, its segments
    and gripper events, the knot times ``t_knots`` (default: the demonstration's) and contact wrenches
    ``wrench_W`` (default: the plan's, the demonstrated wrench moved with the objects), and the plan
    record the later stages rebuild the constraint families from."""
    from tbbf_planner.transfer.evaluator import plan_meta

    meta = {"backend": method, "method": method, "demo_frames": plan.frames.tolist(), "problem": problem.source,
            "plan": plan_meta(problem, plan, {}, method), **(extra_meta or {})}
    t = plan.t if t_knots is None else np.asarray(t_knots, float)
    return JointPath(q=np.asarray(Q, float).copy(), t_demo=t.copy(),
                     segment=plan.seg.astype(np.int64), segments=plan.knot_segments,
                     wrench_W=(plan.wrench_W if wrench_W is None else np.asarray(wrench_W, float)).copy(),
                     events=tuple(GripperEvent(k, a, o) for k, a, o in plan.events), meta=meta).validate()


def worst(fol: IKFollow, rows: np.ndarray | None = None) -> dict[str, float]:
    """The worst position error, rotation error and joint step of ``fol`` (at ``rows``)."""
    idx = np.arange(fol.q.shape[0]) if rows is None else np.asarray(rows, int)
    return {"max_position_error_m": float(fol.position_error[idx].max(initial=0.0)),
            "max_rotation_error_rad": float(fol.rotation_error[idx].max(initial=0.0)),
            "max_joint_step_rad": float(fol.joint_step[idx].max(initial=0.0))}
