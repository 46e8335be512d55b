"""Kinematics and dynamics of the 7 arm joints of the Franka Panda, through Pinocchio.

The model is the URDF of :mod:`tbbf_planner.robot.description` with the two finger joints locked at
``finger_opening`` (their inertia stays, merged into the hand), so ``nq == nv == 7``. A frame ``"tcp"``
(E) is added at ``X_HE`` of the hand. Conventions:

* ``q: (7,) rad``; the world W is the robot base B (``panda_link0``).
* Poses are ``(4, 4)`` homogeneous numpy arrays, ``X_WE`` = pose of the TCP E in W.
* **Jacobian row order is [v; ω] — LINEAR FIRST** (Pinocchio ``LOCAL_WORLD_ALIGNED``): the linear velocity
  of the TCP origin and the angular velocity of E, both expressed in W. This matches the project's wrench
  ordering ``[force; torque]``, so ``tau = J.T @ np.r_[f_W, m_W]`` for a wrench applied at the TCP origin.
  (Drake's spatial velocity Jacobians are ``[ω; v]``: reorder when comparing.)
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.robot.description import RobotDescription, load_description
from tbbf_planner.robot.limits import PandaLimits

__all__ = ["IKStatus", "IKResult", "IKTrackResult", "PandaKinematics"]

log = logging.getLogger(__name__)

_EYE6 = np.eye(6)
_EYE3 = np.eye(3)
_ZERO7 = np.zeros(7)

try:  # the LAPACK gesv kernel np.linalg.solve calls for a (n, n) system and a (n,) right-hand side
    from numpy.linalg import _umath_linalg

    _solve_kernel = functools.partial(_umath_linalg.solve1, signature="dd->d")
except (ImportError, AttributeError):  # another numpy layout: the public function (same kernel)
    _solve_kernel = np.linalg.solve


class IKStatus(enum.Enum):
    """Outcome of an inverse-kinematics solve."""

    SUCCESS = "success"              #: pose reached within both tolerances, q within limits
    NOT_CONVERGED = "not_converged"  #: iterations/restarts exhausted away from the joint limits
    JOINT_LIMITS = "joint_limits"    #: not reached while a joint sat at its limit (likely needs more range)


@dataclass(frozen=True)
class IKResult:
    """Result of :meth:`PandaKinematics.ik`.

    Attributes:
        status: :class:`IKStatus`.
        q: ``(7,)`` rad, the best configuration found (always within the joint limits).
        position_error: m, ``|p_target - p_WE(q)|``.
        rotation_error: rad, angle of ``R_WE(q)^T R_target``.
        iterations: Gauss-Newton iterations over all attempts.
        restarts: random restarts used (0 when the first attempt succeeded).
    """

    status: IKStatus
    q: np.ndarray
    position_error: float
    rotation_error: float
    iterations: int
    restarts: int = 0

    @property
    def ok(self) -> bool:
        return self.status is IKStatus.SUCCESS


@dataclass(frozen=True)
class IKTrackResult:
    """Result of :meth:`PandaKinematics.ik_track`; unpacks as ``Q, ok = result``.

    Attributes:
        status: SUCCESS if every frame succeeded, else the status of the first failed frame.
        q: ``(N, 7)`` rad, the joint path (each row within limits; failed rows hold the best attempt).
        ok: ``(N,)`` bool, frame reached within tolerance without a joint jump over ``max_joint_step``.
        position_error: ``(N,)`` m; rotation_error: ``(N,)`` rad.
        max_joint_step: rad, the largest ``max_j |q[i+1, j] - q[i, j]|`` along the path.
        first_failure: index of the first frame with ``ok`` False, or None.
    """

    status: IKStatus
    q: np.ndarray
    ok: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    max_joint_step: float
    first_failure: int | None

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self.q
        yield self.ok


def _check_q(q, n: int = 7, name: str = "q") -> np.ndarray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ValidationError(f"got shape {arr.shape}" if arr.shape != (n,) else "non-finite entries",
                              field=name, expected=f"finite array of shape ({n},)")
    return arr


def _det3(R: np.ndarray) -> float:
    """``det(R)`` of a ``(3, 3)`` array by cofactors (its sign is what :func:`_check_pose` reads: an R that
    passed the orthonormality test has ``|det R|`` within about 1e-6 of 1)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _check_pose(X, name: str = "X_WE") -> np.ndarray:
    arr = np.asarray(X, dtype=np.float64)
    if arr.shape != (4, 4) or not np.isfinite(arr).all():
        raise ValidationError(f"got shape {arr.shape}", field=name, expected="finite (4, 4) pose")
    R = arr[:3, :3]
    if np.abs(R.T @ R - _EYE3).max() > 1e-6 or _det3(R) < 0:
        raise ValidationError("rotation block is not a rotation matrix", field=name,
                              expected="orthonormal R with det +1 (to 1e-6)")
    return arr


class PandaKinematics:
    """Pinocchio model of the Panda arm (7 DoF, fingers locked) with a TCP frame.

    Not thread-safe (one Pinocchio ``Data`` per instance); make one instance per thread.

    Args:
        description: robot description (default :func:`load_description`).
        limits: joint limits (default :meth:`PandaLimits.load`); they replace the URDF's in the model.
        finger_opening: m per finger at which the fingers are locked (default ``description.finger_opening``).
    """

    def __init__(self, description: RobotDescription | None = None, limits: PandaLimits | None = None,
                 *, finger_opening: float | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.description = desc = description if description is not None else load_description()
        self.limits = lim = limits if limits is not None else PandaLimits.load()
        opening = desc.finger_opening if finger_opening is None else float(finger_opening)
        if not 0.0 <= opening <= lim.gripper.finger_stroke:
            raise ValidationError(f"got {opening}", field="finger_opening",
                                  expected=f"0 <= m <= {lim.gripper.finger_stroke}")
        self.finger_opening = opening

        full = pin.buildModelFromUrdf(str(desc.urdf_path))
        for name in desc.arm_joints + desc.finger_joints:
            if not full.existJointName(name):
                raise ModelError(f"joint '{name}' not in the URDF", file=desc.urdf_path)
        q_ref = pin.neutral(full)
        lock = []
        for name in desc.finger_joints:
            jid = full.getJointId(name)
            q_ref[full.joints[jid].idx_q] = opening
            lock.append(jid)
        model = pin.buildReducedModel(full, lock, q_ref)
        if tuple(model.names[1:]) != tuple(desc.arm_joints) or model.nq != 7 or model.nv != 7:
            raise ModelError(f"reduced model has joints {list(model.names[1:])}", file=desc.urdf_path,
                             expected=f"exactly {list(desc.arm_joints)}")
        if tuple(lim.joint_names) != tuple(desc.arm_joints):
            raise ModelError(f"limits are for joints {list(lim.joint_names)}", file=lim.source,
                             field="joints.names", expected=f"{list(desc.arm_joints)}")
        model.lowerPositionLimit = lim.q_min.copy()
        model.upperPositionLimit = lim.q_max.copy()
        model.velocityLimit = lim.dq_max.copy()
        model.effortLimit = lim.tau_max.copy()

        if not model.existFrame(desc.tcp_parent):
            raise ModelError(f"TCP parent link '{desc.tcp_parent}' not in the URDF", file=desc.source,
                             field="tcp.parent")
        parent_id = model.getFrameId(desc.tcp_parent)
        parent = model.frames[parent_id]
        placement = parent.placement * pin.SE3(np.asarray(desc.X_HE[:3, :3]), np.asarray(desc.X_HE[:3, 3]))
        self._tcp_id = model.addFrame(
            pin.Frame(desc.tcp_name, parent.parentJoint, parent_id, placement, pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()

        self._lower = lim.q_min.copy()
        self._upper = lim.q_max.copy()
        self._q_nominal = np.asarray(desc.q_nominal, dtype=np.float64).copy()
        for a in (self._lower, self._upper, self._q_nominal):
            a.setflags(write=False)
        self._bounds_by_margin: dict[float, tuple[np.ndarray, np.ndarray, bool]] = {}
        if not self.within_limits(self._q_nominal):
            raise ModelError("q_nominal is outside the joint limits", file=desc.source, field="q_nominal")
        log.debug("PandaKinematics: %s, fingers locked at %.4f m", desc.urdf_path.name, opening)

    # --- properties --------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return 7

    @property
    def lower(self) -> np.ndarray:
        """``(7,)`` rad, lower joint limits (read-only)."""
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        """``(7,)`` rad, upper joint limits (read-only)."""
        return self._upper

    @property
    def q_nominal(self) -> np.ndarray:
        """``(7,)`` rad, nominal posture (read-only)."""
        return self._q_nominal

    @property
    def tcp_frame_id(self) -> int:
        return self._tcp_id

    def within_limits(self, q, margin: float = 0.0) -> bool:
        """Whether ``q (7,)`` rad lies in ``[lower + margin, upper - margin]``."""
        q = _check_q(q)
        return bool(np.all(q >= self._lower + margin) and np.all(q <= self._upper - margin))

    # --- kinematics --------------------------------------------------------------------------------
    def _frame_id(self, frame_name: str) -> int:
        if not self.model.existFrame(frame_name):
            raise ValidationError(f"unknown frame '{frame_name}'", field="frame_name",
                                  expected="a link or frame of the Panda model, or 'tcp'")
        return self.model.getFrameId(frame_name)

    def fk(self, q) -> np.ndarray:
        """``X_WE (4, 4)``: pose of the TCP in the world for ``q (7,)`` rad."""
        pin = self._pin
        q = _check_q(q)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self._tcp_id).homogeneous.copy()

    def frame_pose(self, q, frame_name: str) -> np.ndarray:
        """``X_WF (4, 4)``: pose of frame/link ``frame_name`` in the world for ``q (7,)`` rad."""
        pin = self._pin
        q = _check_q(q)
        fid = self._frame_id(frame_name)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous.copy()

    def fk_batch(self, Q) -> np.ndarray:
        """``X_WE (N, 4, 4)`` for ``Q (N, 7)`` rad."""
        pin = self._pin
        Q = np.asarray(Q, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != 7 or not np.all(np.isfinite(Q)):
            raise ValidationError(f"got shape {Q.shape}", field="Q", expected="finite array of shape (N, 7)")
        out = np.empty((Q.shape[0], 4, 4))
        model, data, fid = self.model, self.data, self._tcp_id
        for i, q in enumerate(Q):
            pin.forwardKinematics(model, data, q)
            out[i] = pin.updateFramePlacement(model, data, fid).homogeneous
        return out

    def jacobian(self, q) -> np.ndarray:
        """TCP Jacobian ``J (6, 7)``, rows ``[v; ω]`` (LINEAR FIRST), expressed in W at the TCP origin.

        ``np.r_[v_WE, w_WE] = J @ dq`` with ``v_WE`` m/s the TCP origin's velocity and ``w_WE`` rad/s.
        """
        q = _check_q(q)
        return self._pin.computeFrameJacobian(self.model, self.data, q, self._tcp_id,
                                              self._pin.LOCAL_WORLD_ALIGNED).copy()

    def manipulability(self, q) -> float:
        """Yoshikawa manipulability ``sqrt(det(J Jᵀ))`` of the TCP Jacobian (mixed units, m and rad)."""
        J = self.jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def min_singular_value(self, q) -> float:
        """Smallest singular value of the ``(6, 7)`` TCP Jacobian."""
        return float(np.linalg.svd(self.jacobian(q), compute_uv=False)[-1])

    # --- dynamics ----------------------------------------------------------------------------------
    def gravity(self, q) -> np.ndarray:
        """``tau_g (7,)`` N·m: joint torques that hold ``q (7,)`` rad static against gravity."""
        q = _check_q(q)
        return self._pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """``tau (7,)`` N·m = M(q) ddq + C(q, dq) dq + g(q) (RNEA) for q rad, dq rad/s, ddq rad/s²."""
        q, dq, ddq = _check_q(q), _check_q(dq, name="dq"), _check_q(ddq, name="ddq")
        return self._pin.rnea(self.model, self.data, q, dq, ddq).copy()

    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space inertia ``M (7, 7)`` kg·m² (symmetric) at ``q (7,)`` rad."""
        q = _check_q(q)
        M = self._pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    # --- inverse kinematics ------------------------------------------------------------------------
    def _bounds(self, margin: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(lower + margin, upper - margin, whether lower + margin < upper - margin in every joint)``,
        kept per margin (read-only arrays)."""
        key = float(margin)
        out = self._bounds_by_margin.get(key)
        if out is None:
            lo, hi = self._lower + margin, self._upper - margin
            lo.setflags(write=False)
            hi.setflags(write=False)
            out = self._bounds_by_margin[key] = (lo, hi, bool(np.all(lo < hi)))
        return out

    def _solve(self, T, q0: np.ndarray, ptol: float, rtol: float, max_iters: int, lo: np.ndarray,
               hi: np.ndarray, null_gain: float, max_step: float, ordered: bool | None = None):
        """Damped least squares on the SE(3) log error from ``q0`` (``ordered``: whether ``lo < hi`` in
        every joint, computed where not given).

        Returns ``(q, position_error, rotation_error, iterations, at_limit (7,) bool)``.

        Long: one loop; its arithmetic is kept operation for operation (the same numpy and LAPACK calls
        on the same operands), only the Python work around it is cut: the 6 x 6 system goes straight to
        numpy's LAPACK ``gesv`` kernel (what ``np.linalg.solve`` calls, without its argument checks;
        :func:`np.linalg.solve` is called again where the result is not finite, so a singular system
        raises as before), the target's translation is read once, and the active set's test is skipped
        while no joint sits at a limit (``q`` is clipped into ``[lo, hi]``, so ``q <= lo`` exactly when the
        unclipped step reached ``lo``).
        """
        pin, model, data, fid = self._pin, self.model, self.data, self._tcp_id
        local = pin.LOCAL
        joint_jacobians, frame_placement, frame_jacobian = (pin.computeJointJacobians, pin.updateFramePlacement,
                                                            pin.getFrameJacobian)
        log6, jlog6 = pin.log6, pin.Jlog6
        solve6, maximum, minimum = _solve_kernel, np.maximum, np.minimum
        q_nominal, p_target = self._q_nominal, T.translation
        sqrt = math.sqrt
        if ordered is None:
            ordered = bool(np.all(lo < hi))
        q = np.clip(q0, lo, hi)
        at_limit = np.zeros(7, dtype=bool)
        at_lo, at_hi = q <= lo, q >= hi
        nonzero = np.count_nonzero
        pinned = bool(nonzero(at_lo) or nonzero(at_hi))
        pos_err = rot_err = math.inf
        far_p, far_r = 10.0 * ptol, 10.0 * rtol
        for it in range(max_iters + 1):
            joint_jacobians(model, data, q)
            X = frame_placement(model, data, fid)
            dX = X.actInv(T)
            err = log6(dX).vector
            dp = p_target - X.translation
            pos_err = sqrt(float(dp @ dp))
            w = err[3:]
            rot_err = sqrt(float(w @ w))
            if pos_err <= ptol and rot_err <= rtol:
                return q, pos_err, rot_err, it, at_limit
            if it == max_iters:
                break
            J = jlog6(dX.inverse()) @ frame_jacobian(model, data, fid, local)
            # Levenberg-Marquardt-like damping: tiny near the solution, larger far away (robust there
            # and near singularities).
            damping = 1e-6 + 1e-3 * float(err @ err)
            # Null-space pull toward the nominal posture, only while far from the target: near it the
            # pull would keep re-creating task error and slow the final (quadratic) convergence.
            z = null_gain * (q_nominal - q) if pos_err > far_p or rot_err > far_r else _ZERO7
            Jf, zf = J, z
            for rnd in range(2):  # one active-set pass: freeze joints that push against their limits
                # dq = z + J⁺ (err - J z): task step plus the projection of z onto J's null space.
                A = Jf @ Jf.T
                A += damping * _EYE6
                b = err - Jf @ zf
                y = solve6(A, b)
                dq = zf + Jf.T @ y
                if not pinned or rnd == 1:
                    break
                blocked = (at_lo & (dq < 0.0)) | (at_hi & (dq > 0.0))
                if not nonzero(blocked):
                    break
                free = ~blocked
                Jf, zf = J * free, z * free  # the second pass's step is kept whatever its own test says
            steps = dq.tolist()
            step = max(map(abs, steps))  # = float(np.abs(dq).max()) while dq is finite
            if not math.isfinite(sum(steps)):
                np.linalg.solve(A, b)  # raises LinAlgError where the system is singular
                step = float(np.abs(dq).max())
            if step > max_step:
                dq *= max_step / step
            q_new = q + dq
            if ordered:  # q is clipped into [lo, hi]: q <= lo exactly where q_new <= lo (likewise hi)
                at_lo, at_hi = q_new <= lo, q_new >= hi
                at_limit = at_lo | at_hi
                pinned = nonzero(at_limit) > 0
                q = minimum(maximum(q_new, lo, out=q_new), hi, out=q_new)
            else:
                at_limit = (q_new <= lo) | (q_new >= hi)
                q = minimum(maximum(q_new, lo), hi)
                at_lo, at_hi = q <= lo, q >= hi
                pinned = bool(nonzero(at_lo) or nonzero(at_hi))
        return q, pos_err, rot_err, max_iters, at_limit

    def ik(self, X_WE_target, q_init=None, *, position_tol: float = 1e-4, rotation_tol: float = 1e-3,
           max_iters: int = 60, restarts: int = 8, rng: np.random.Generator | int | None = None,
           margin: float = 1e-4, nullspace_gain: float = 0.02, max_step: float = 0.4) -> IKResult:
        """Inverse kinematics of the TCP: find ``q (7,)`` rad with ``fk(q) ≈ X_WE_target``.

        Damped least squares on the SE(3) log error (body frame, with ``Jlog6``), joints clipped into
        ``[lower + margin, upper - margin]`` with a one-pass active set, and a null-space pull toward
        ``q_nominal``. If the attempt from ``q_init`` fails, it restarts from up to ``restarts`` random
        configurations drawn uniformly within the limits from ``rng`` (default: a fresh generator seeded
        with 0, so results are deterministic).

        Args:
            X_WE_target: ``(4, 4)`` target pose of the TCP in W.
            q_init: ``(7,)`` rad start (default ``q_nominal``); warm-start from a nearby solution for speed.
            position_tol: m; rotation_tol: rad.
            max_iters: iterations per attempt. restarts: random restarts after a failed first attempt.
            margin: rad kept from the joint limits. nullspace_gain: 1/iteration pull toward q_nominal
                (0 disables). max_step: rad, largest joint change per iteration.

        Returns:
            :class:`IKResult` (the best attempt when none succeeded).
        """
        pin = self._pin
        X = _check_pose(X_WE_target, "X_WE_target")
        q0 = self._q_nominal if q_init is None else _check_q(q_init, name="q_init")
        T = pin.SE3(X[:3, :3].copy(), X[:3, 3].copy())
        lo, hi, ordered = self._bounds(margin)
        q, pe, re, iters, at_limit = self._solve(T, q0, position_tol, rotation_tol, max_iters, lo, hi,
                                                 nullspace_gain, max_step, ordered)
        total = iters
        best = (q, pe, re, at_limit)
        used = 0
        if not (pe <= position_tol and re <= rotation_tol) and restarts > 0:
            gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(0 if rng is None else rng)
            for used in range(1, restarts + 1):
                q, pe, re, iters, at_limit = self._solve(T, gen.uniform(lo, hi), position_tol, rotation_tol,
                                                         max_iters, lo, hi, nullspace_gain, max_step, ordered)
                total += iters
                if pe / position_tol + re / rotation_tol < best[1] / position_tol + best[2] / rotation_tol:
                    best = (q, pe, re, at_limit)
                if pe <= position_tol and re <= rotation_tol:
                    break
        q, pe, re, at_limit = best
        if pe <= position_tol and re <= rotation_tol:
            status = IKStatus.SUCCESS
        elif at_limit.any():
            status = IKStatus.JOINT_LIMITS
        else:
            status = IKStatus.NOT_CONVERGED
        return IKResult(status, q.copy(), pe, re, total, used)

    def ik_track(self, X_WE_seq, q_init=None, *, position_tol: float = 1e-4, rotation_tol: float = 1e-3,
                 max_joint_step: float = 0.5, substeps: int = 8, max_iters: int = 60,
                 nullspace_gain: float = 0.02, posture_gain: float = 0.0,
                 stop_on_failure: bool = False) -> IKTrackResult:
        """Track a dense pose sequence by warm starts, keeping the joint path continuous.

        Each frame starts from the previous frame's solution, without random restarts (they could jump
        to another IK branch). A frame that fails directly is approached in ``substeps`` SE(3)-interpolated
        steps from the previous solution's pose. A frame counts as failed if it is not reached within
        tolerance or its joints move more than ``max_joint_step`` rad from the previous frame.

        Args:
            X_WE_seq: ``(N, 4, 4)`` TCP poses in W.
            q_init: ``(7,)`` rad near the first pose (default ``q_nominal``); the first frame alone may use
                random restarts if the start is far.
            max_joint_step: rad, largest joint change between consecutive frames counted as continuous.
            posture_gain: per frame, the warm start first moves this fraction of the way toward
                ``q_nominal`` (range-normalised) inside the TCP Jacobian's null space, so a long path
                keeps the redundant elbow away from the joint limits (as a guided arm's null-space
                stiffness does); 0 disables it.
            stop_on_failure: return at the first failed frame (later rows then repeat its best attempt
                and are marked not ok), for callers that discard a failed path anyway.

        Returns:
            :class:`IKTrackResult` (``Q, ok = result`` unpacks).
        """
        pin = self._pin
        Xs = np.asarray(X_WE_seq, dtype=np.float64)
        if Xs.ndim != 3 or Xs.shape[1:] != (4, 4) or Xs.shape[0] == 0:
            raise ValidationError(f"got shape {Xs.shape}", field="X_WE_seq", expected="(N, 4, 4) poses, N >= 1")
        n = Xs.shape[0]
        Q = np.empty((n, 7))
        ok = np.zeros(n, dtype=bool)
        pe = np.empty(n)
        re = np.empty(n)
        statuses: list[IKStatus] = []
        kw = dict(position_tol=position_tol, rotation_tol=rotation_tol, max_iters=max_iters,
                  nullspace_gain=nullspace_gain)
        q_prev = self._q_nominal if q_init is None else _check_q(q_init, name="q_init")
        for i in range(n):
            X = _check_pose(Xs[i], f"X_WE_seq[{i}]")
            q_start = q_prev
            if posture_gain > 0.0 and i > 0:
                J = self.jacobian(q_prev)
                span = self.upper - self.lower
                W = span ** 2  # weight the pull by joint range: far-from-centre joints move most
                z = posture_gain * (self._q_nominal - q_prev)
                Jw = J * W
                N_z = z - Jw.T @ np.linalg.solve(Jw @ J.T + 1e-9 * np.eye(6), J @ z)
                q_start = np.clip(q_prev + N_z, self.lower, self.upper)
            r = self.ik(X, q_start, restarts=8 if i == 0 else 0, **kw)
            if not r.ok and i > 0:
                # Approach the frame in small steps along the SE(3) geodesic from the previous pose.
                T_prev = pin.SE3(self.fk(q_prev))
                T = pin.SE3(X[:3, :3].copy(), X[:3, 3].copy())
                xi = pin.log6(T_prev.actInv(T)).vector
                q_sub = q_prev
                for k in range(1, substeps + 1):
                    X_k = (T_prev * pin.exp6(xi * (k / substeps))).homogeneous
                    r = self.ik(X_k, q_sub, restarts=0, **kw)
                    q_sub = r.q
            Q[i], pe[i], re[i] = r.q, r.position_error, r.rotation_error
            jump = float(np.abs(r.q - q_prev).max()) if i > 0 else 0.0
            ok[i] = r.ok and jump <= max_joint_step
            statuses.append(r.status if r.status is not IKStatus.SUCCESS or ok[i] else IKStatus.NOT_CONVERGED)
            q_prev = r.q
            if stop_on_failure and not ok[i]:
                Q[i + 1:], pe[i + 1:], re[i + 1:] = r.q, r.position_error, r.rotation_error
                statuses.extend([statuses[-1]] * (n - i - 1))
                break
        steps = np.abs(np.diff(Q, axis=0)).max(axis=1) if n > 1 else np.zeros(0)
        first = None if ok.all() else int(np.argmin(ok))
        status = IKStatus.SUCCESS if first is None else statuses[first]
        if first is not None:
            log.info("ik_track: %d of %d frames failed (first at %d)", int((~ok).sum()), n, first)
        return IKTrackResult(status, Q, ok, pe, re, float(steps.max()) if steps.size else 0.0, first)
