"""DMP transfer (movement_primitives' ``CartesianDMP``) as a method, the transfer benchmark's DMP baseline
run through the whole pipeline.

One Cartesian DMP per therblig segment imitates the demonstration's TCP path of that segment (positions
and orientations at the demonstration's 10 Hz), starts where the previous segment's DMP ended (the first
at the demonstration's first pose) and is aimed at the segment's retargeted end pose (the demonstrated
end pose mapped by the transform of the object the segment acts on,
:func:`tbbf_planner.transfer.retarget.build_plan`). The rollout is followed by inverse kinematics frame
by frame (each frame seeded with the previous solution); the path keeps the plan's knots; no optimisation, no collision
avoidance. The shape between start and goal is the demonstrated one in world coordinates (a DMP does
not turn its forcing term with the object): that is the baseline.

``movement_primitives`` (with ``pytransform3d``) is an optional dependency; without it the method
raises :class:`tbbf_planner.errors.ModelError` naming the package.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.baselines.common import (BaselineOutcome, frame_poses, failed_segments, failure_message, follow_by_ik,
                                           knot_path, worst)
from tbbf_planner.errors import ModelError

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["N_WEIGHTS", "dmp_available", "plan_dmp"]

#: basis functions per dimension of each segment's DMP
N_WEIGHTS = 20


def _cartesian_dmp():
    """movement_primitives' ``CartesianDMP`` class, or a named error if the package is missing."""
    try:
        from movement_primitives.dmp import CartesianDMP
    except ImportError as exc:
        raise ModelError(f"the DMP baseline needs movement_primitives (and pytransform3d): {exc}",
                         field="method", expected="pip install movement_primitives pytransform3d, "
                                                  "or another method") from None
    return CartesianDMP


def dmp_available() -> bool:
    """Whether movement_primitives imports here."""
    try:
        _cartesian_dmp()
    except ModelError:
        return False
    return True


def _pq(X: np.ndarray) -> np.ndarray:
    """``(N, 7)``: positions and unit quaternions ``(w, x, y, z)`` with a continuous sign, of ``X (N, 4, 4)``."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(X[:, :3, :3]).as_quat()
    q = np.c_[q[:, 3], q[:, :3]]
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return np.c_[X[:, :3, 3], q]


def _poses(P: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` poses of ``P (N, 7)`` [position, quaternion (w, x, y, z)]."""
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (P.shape[0], 1, 1))
    X[:, :3, 3] = P[:, :3]
    X[:, :3, :3] = Rotation.from_quat(np.c_[P[:, 4:], P[:, 3]]).as_matrix()
    return X


def dmp_poses(problem: TransferProblem, dense) -> np.ndarray:
    """``(F, 4, 4)`` the DMP rollouts at every demonstration frame, segment by segment (``dense``: the
    stride-1 plan, :func:`~tbbf_planner.baselines.common.frame_poses`, whose poses give the goals)."""
    from scipy.spatial.transform import Rotation

    CartesianDMP = _cartesian_dmp()
    demo = problem.demo
    Xd = np.tile(np.eye(4), (demo.n_frames, 1, 1))
    Xd[:, :3, 3] = demo.p_WE
    Xd[:, :3, :3] = Rotation.from_rotvec(demo.rvec_WE).as_matrix()
    dt = float(demo.dt)
    X_out = np.empty_like(dense.X)
    start = None
    for s in problem.segments:
        goal = _pq(dense.X[s.stop - 1:s.stop])[0]
        Y = _pq(Xd[s.start:s.stop])
        if start is not None and Y[0, 3:] @ start[3:] < 0:
            Y[:, 3:] *= -1.0
        if goal[3:] @ Y[-1, 3:] < 0:
            goal[3:] *= -1.0
        n = Y.shape[0]
        if n < 3:  # too short to imitate: the retargeted poses
            X_out[s.start:s.stop] = dense.X[s.start:s.stop]
            start = goal
            continue
        T = np.arange(n) * dt
        dmp = CartesianDMP(execution_time=float(T[-1]), dt=dt, n_weights_per_dim=N_WEIGHTS)
        dmp.imitate(T, Y)
        dmp.configure(start_y=Y[0] if start is None else start, goal_y=goal)
        tt, P = dmp.open_loop()
        idx = np.clip(np.searchsorted(tt, T - 1e-9), 0, len(tt) - 1)
        X_out[s.start:s.stop] = _poses(P[idx])
        start = P[idx[-1]].copy()
    return X_out


def plan_dmp(problem: TransferProblem, kin: PandaKinematics | None = None) -> BaselineOutcome:
    """The DMP transfer of ``problem``, followed by IK frame by frame; the path keeps the plan's knots.

    Raises:
        ModelError: movement_primitives is not installed.
    """
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.retarget import build_plan

    t0 = time.perf_counter()
    _cartesian_dmp()
    kin = PandaKinematics(limits=problem.panda_limits()) if kin is None else kin
    plan, dense = build_plan(problem), frame_poses(problem)
    X = dmp_poses(problem, dense)
    tol = problem.tolerances
    fol = follow_by_ik(kin, X, problem.demo.q[0], position_tol=tol.keyframe_position,
                       rotation_tol=tol.keyframe_rotation)
    path = knot_path(problem, plan, fol.q[plan.frames], "dmp")
    failed = failed_segments(dense.segments, dense.seg, fol, np.arange(dense.seg.size))
    key = plan.frames[plan.keyframes]
    err = np.linalg.norm(X[key, :3, 3] - dense.X[key, :3, 3], axis=1)
    stats = {"method": "dmp", "knots": plan.n, "frames_followed": int(dense.seg.size),
             "plan_time_s": time.perf_counter() - t0,
             "keyframe_distance_max_m": float(err.max(initial=0.0)), **worst(fol, plan.frames)}
    if failed:
        return BaselineOutcome("dmp", False, path, failure_message("dmp", failed), failed, stats)
    return BaselineOutcome("dmp", True, path, f"dmp: {plan.n} knots followed by IK", [], stats)
