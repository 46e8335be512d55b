"""The constraint families of a transfer (see :mod:`tbbf_planner.transfer.family` for the interface),
built for one plan by :func:`build_families`, and the shape-keeping cost.

Families (``name``: unit):

* ``joint_position``: rad — ``q_min + margin <= q <= q_max - margin`` (variable bounds in a back-end).
* ``joint_velocity``: rad/s, ``joint_acceleration``: rad/s² — finite differences at the demonstration's
  timing of the knots, within the scaled datasheet limits.
* ``hold_still``: rad — equal configurations inside Rest / Delay.
* ``refined_knot``: rad — a knot added by the knot refinement on the chord of the interval it splits.
* ``keyframe_position``: m, ``keyframe_orientation``: rad — hard object-relative keyframes.
* ``path_position``: m, ``path_orientation``: rad — object-relative path of Grasp / Use / Release.
* ``singularity``: manipulability ``sqrt(det(J Jᵀ))`` above ``manipulability_min``.
* ``torque``: N·m — ``|g(q) - J(q)ᵀ w| <= (1 - torque_margin) tau_max`` with ``w`` the retargeted,
  clamped demonstration wrench on the hand.
* ``table_clearance``, ``object_clearance``: m — :mod:`tbbf_planner.transfer.clearance`.
* ``retreat``: m — the hand backs off a placed object along its approach axis.

The tables keyed by family name (:data:`FAMILY_UNITS`, :data:`FORMULATION`, :data:`TIMING_FAMILIES`)
are derived from the classes' attributes (:data:`FAMILY_CLASSES`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from tbbf_planner.transfer.clearance import (ObjectClearance, TableClearance, interval_clearance,
                                             sample_clearance)
from tbbf_planner.transfer.family import INF, Family, NumericCache, Rows, evaluate_numeric, no_rows
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import Plan
from tbbf_planner.transfer.self_clearance import SelfClearance

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["FAMILY_CLASSES", "FAMILY_UNITS", "FORMULATION", "TIMING_FAMILIES", "Family", "NumericCache",
           "ObjectClearance", "Rows", "SelfClearance", "TableClearance", "build_families", "evaluate_numeric",
           "interval_clearance", "objective", "sample_clearance"]

#: the formulation of the four pose families in each back-end
_POSE_CASADI = "shared family rows (CasADi, exact derivatives, per-knot kinematics mapped)"
#: the formulation of the linear joint families read off their rows by the Drake back-end
_LINEAR_DRAKE = "Drake LinearConstraint per row (read off the shared family rows)"
#: the formulation of the families the Drake back-end has no constraint of its own for
_CASADI_IN_DRAKE = "shared family rows evaluated by CasADi, one Drake constraint per knot (no Drake equivalent)"


class JointPosition(Family):
    """``q_min + margin <= q <= q_max - margin`` at every knot."""

    name, unit, linear = "joint_position", "rad", True
    diagnosis_group = "joint_position"
    formulation = {"casadi": "IPOPT variable bounds", "drake": "Drake BoundingBoxConstraint"}

    def __init__(self, plan: Plan, q_min, q_max, margin: float):
        self.n = plan.n
        self.lo = np.asarray(q_min) + margin
        self.hi = np.asarray(q_max) - margin

    def evaluate(self, Q, sp) -> Rows:
        n = self.n
        return Rows(ca.vec(Q), np.tile(self.lo, n), np.tile(self.hi, n), np.repeat(np.arange(n), 7),
                    np.tile(np.arange(7), n))


class JointVelocity(Family):
    """Finite-difference joint speeds at the demonstration's timing within the scaled limits."""

    name, unit, linear = "joint_velocity", "rad/s", True
    diagnosis_group = "joint_timing"
    timing_dependent = True
    #: the Drake back-end gets the rows near their bounds only (one LinearConstraint per row is costly
    #: there); IPOPT gets every one
    prune = {"drake": ("rel", 0.5)}
    formulation = {"casadi": "linear rows (finite differences) of the shared family, every row",
                   "drake": _LINEAR_DRAKE}

    def __init__(self, plan: Plan, dq_max, scale: float):
        self.dt = np.diff(plan.t)
        self.lim = np.asarray(dq_max) * scale
        self.n = plan.n

    def evaluate(self, Q, sp) -> Rows:
        m = self.n - 1
        V = (Q[:, 1:] - Q[:, :-1]) / ca.repmat(ca.DM(self.dt).T, 7, 1)
        return Rows(ca.vec(V), np.tile(-self.lim, m), np.tile(self.lim, m), np.repeat(np.arange(m), 7),
                    np.tile(np.arange(7), m))


class JointAcceleration(Family):
    """Finite-difference joint accelerations at the demonstration's timing within the scaled limits."""

    name, unit, linear = "joint_acceleration", "rad/s^2", True
    diagnosis_group = "joint_timing"
    timing_dependent = True
    prune = {"drake": ("rel", 0.5)}
    formulation = {"casadi": "linear rows (finite differences) of the shared family, every row",
                   "drake": _LINEAR_DRAKE}

    def __init__(self, plan: Plan, ddq_max, scale: float):
        self.dt = np.diff(plan.t)
        self.lim = np.asarray(ddq_max) * scale
        self.n = plan.n

    def evaluate(self, Q, sp) -> Rows:
        m = self.n - 2
        if m <= 0:
            return no_rows()
        dt = self.dt
        V = (Q[:, 1:] - Q[:, :-1]) / ca.repmat(ca.DM(dt).T, 7, 1)
        h = 0.5 * (dt[1:] + dt[:-1])
        A = (V[:, 1:] - V[:, :-1]) / ca.repmat(ca.DM(h).T, 7, 1)
        return Rows(ca.vec(A), np.tile(-self.lim, m), np.tile(self.lim, m), np.repeat(np.arange(1, m + 1), 7),
                    np.tile(np.arange(7), m))


def _joint_equalities(D, knots: np.ndarray) -> Rows:
    """Rows ``D = 0`` of a ``(7, m)`` joint difference, one column per knot of ``knots (m,)``."""
    m = len(knots)
    return Rows(ca.vec(D), np.zeros(7 * m), np.zeros(7 * m), np.repeat(knots, 7), np.tile(np.arange(7), m))


class HoldStill(Family):
    """Equal configurations at the consecutive knots of a Rest / Delay."""

    name, unit, linear = "hold_still", "rad", True
    report_tol = 1e-5
    diagnosis_group = "hold_still"
    formulation = {"casadi": "linear equality rows of the shared family", "drake": _LINEAR_DRAKE}

    def __init__(self, plan: Plan):
        self.pairs = plan.hold_pairs

    def evaluate(self, Q, sp) -> Rows:
        if len(self.pairs) == 0:
            return no_rows()
        return _joint_equalities(Q[:, list(self.pairs[:, 1])] - Q[:, list(self.pairs[:, 0])], self.pairs[:, 1])


class RefinedKnot(Family):
    """``q_m = (q_a + q_b) / 2`` for each :attr:`Plan.ties` triplet: a knot added between two Transport knots
    by the knot refinement lies on their chord, so the clearance rows at it bound the interval it splits
    (a free knot there would let the path jump past the object between it and its neighbours)."""

    name, unit, linear = "refined_knot", "rad", True
    report_tol = 1e-5
    diagnosis_group = "refined_knot"
    formulation = {"casadi": "linear equality rows of the shared family", "drake": _LINEAR_DRAKE}

    def __init__(self, plan: Plan):
        self.ties = plan.ties

    def evaluate(self, Q, sp) -> Rows:
        if len(self.ties) == 0:
            return no_rows()
        t = self.ties
        return _joint_equalities(Q[:, list(t[:, 1])] - 0.5 * (Q[:, list(t[:, 0])] + Q[:, list(t[:, 2])]), t[:, 1])


class PosePosition(Family):
    """``|p_WE(q_k) - p_ref_k|² <= tol²`` at the given knots (measured in m)."""

    unit = "m"
    diagnosis_group = "pose"
    formulation = {"casadi": _POSE_CASADI,
                   "drake": "Drake PositionConstraint (box of half-width tol/sqrt(3), inside the reported ball)"}

    def __init__(self, name: str, plan: Plan, knots: np.ndarray, tol: float):
        self.name = name
        self.knots = np.asarray(knots, dtype=int)
        self.p_ref = plan.X_ref[self.knots, :3, 3].T.copy()
        self.tol = float(tol)
        self.report_tol = 1e-6

    def evaluate(self, Q, sp) -> Rows:
        K = self.knots.size
        if K == 0:
            return no_rows()
        p, _ = sp.view(Q).fk(self.knots)
        e = p - ca.DM(self.p_ref)
        g = ca.sum1(e * e).T
        # the solver's bound sits 2 % inside the tolerance, so its own feasibility slack stays within it
        return Rows(g, np.full(K, -INF), np.full(K, (0.98 * self.tol) ** 2), self.knots, np.zeros(K, int))

    def measure(self, g, lb, ub):
        d = np.sqrt(np.maximum(g, 0.0))
        return np.maximum(d - self.tol, 0.0), self.tol - d


class KeyframePosition(PosePosition):
    """:class:`PosePosition` at the plan's keyframes."""

    name = "keyframe_position"

    def __init__(self, plan: Plan, tol: float):
        super().__init__(self.name, plan, plan.keyframes, tol)


class PathPosition(PosePosition):
    """:class:`PosePosition` at the plan's contact path knots."""

    name = "path_position"

    def __init__(self, plan: Plan, tol: float):
        super().__init__(self.name, plan, plan.path, tol)


class PoseOrientation(Family):
    """``cos(angle(R_ref_kᵀ R_WE(q_k))) >= cos(tol)`` at the given knots (measured in rad)."""

    unit = "rad"
    diagnosis_group = "pose"
    formulation = {"casadi": _POSE_CASADI, "drake": "Drake OrientationConstraint (0.98 tol)"}

    def __init__(self, name: str, plan: Plan, knots: np.ndarray, tol: float):
        self.name = name
        self.knots = np.asarray(knots, dtype=int)
        self.R_ref = np.concatenate([plan.X_ref[k, :3, :3] for k in self.knots], axis=1) if self.knots.size \
            else np.zeros((3, 0))
        self.tol = float(tol)
        self.report_tol = 1e-5

    def evaluate(self, Q, sp) -> Rows:
        K = self.knots.size
        if K == 0:
            return no_rows()
        _, R = sp.view(Q).fk(self.knots)
        tr = ca.sum1(ca.reshape(ca.sum1(R * ca.DM(self.R_ref)), 3, K)).T
        g = 0.5 * (tr - 1.0)
        return Rows(g, np.full(K, np.cos(0.98 * self.tol)), np.full(K, INF), self.knots, np.zeros(K, int))

    def measure(self, g, lb, ub):
        ang = np.arccos(np.clip(g, -1.0, 1.0))
        return np.maximum(ang - self.tol, 0.0), self.tol - ang


class KeyframeOrientation(PoseOrientation):
    """:class:`PoseOrientation` at the plan's keyframes."""

    name = "keyframe_orientation"

    def __init__(self, plan: Plan, tol: float):
        super().__init__(self.name, plan, plan.keyframes, tol)


class PathOrientation(PoseOrientation):
    """:class:`PoseOrientation` at the plan's contact path knots."""

    name = "path_orientation"

    def __init__(self, plan: Plan, tol: float):
        super().__init__(self.name, plan, plan.path, tol)


class Singularity(Family):
    """Yoshikawa's manipulability ``sqrt(det(J Jᵀ))`` above ``w_min`` at every knot."""

    name, unit = "singularity", "-"
    report_tol = 1e-6
    row_mask = "knots"
    diagnosis_group = "singularity"
    prune = {"casadi": ("abs", 0.02), "drake": ("abs", 0.02)}
    formulation = {"casadi": "shared family rows (CasADi), active set", "drake": _CASADI_IN_DRAKE}

    def __init__(self, plan: Plan, w_min: float):
        self.n = plan.n
        self.w_min = float(w_min)

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:
        """The rows at the knots of ``active`` (a knot mask; None: every knot)."""
        ks = np.arange(self.n) if active is None else np.flatnonzero(active)
        if ks.size == 0:
            return no_rows()
        g = sp.view(Q).manipulability_sq(ks).T
        # the solver's bound sits 1 % inside the limit, so its feasibility slack on w² stays within it
        return Rows(g, np.full(ks.size, (1.01 * self.w_min) ** 2), np.full(ks.size, INF), ks, np.zeros(ks.size, int))

    def measure(self, g, lb, ub):
        w = np.sqrt(np.maximum(g, 0.0))
        return np.maximum(self.w_min - w, 0.0), w - self.w_min


class Torque(Family):
    """``|g(q) - J(q)ᵀ w| <= (1 - margin) tau_max`` per joint at every knot, ``w`` the plan's wrench."""

    name, unit = "torque", "N*m"
    report_tol = 1e-4
    row_mask = "knots"
    diagnosis_group = "torque"
    prune = {"casadi": ("rel", 0.6), "drake": ("rel", 0.6)}
    formulation = {"casadi": "shared family rows (CasADi), active set", "drake": _CASADI_IN_DRAKE}

    def __init__(self, plan: Plan, tau_max, margin: float):
        self.n = plan.n
        self.lim = np.asarray(tau_max) * (1.0 - margin)
        self.w = plan.wrench_W.T.copy()

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:
        """The rows at the knots of ``active`` (a knot mask; None: every knot)."""
        ks = np.arange(self.n) if active is None else np.flatnonzero(active)
        n = ks.size
        if n == 0:
            return no_rows()
        tau = sp.view(Q).torque(ks, ca.DM(self.w[:, ks]))
        return Rows(ca.vec(tau), np.tile(-self.lim, n), np.tile(self.lim, n), np.repeat(ks, 7),
                    np.tile(np.arange(7), n))


class Retreat(Family):
    """After a Release the hand backs off the placed object along its approach axis: at each retreat
    knot ``k`` of :attr:`Plan.retreat` (its Release's last knot ``k0``), with ``u = -z_E`` the retreat
    direction of the reference place pose (up, for a hand that points down), ``h`` the TCP's travel along
    ``u`` from the reference place position and ``d`` its distance from that line,
    ``slope h + slack max(1, h / height) - d >= 0``: the knot inside a cone about ``u`` whose chord from
    the place position keeps within ``slope h + slack`` of the line until the TCP has backed off
    ``height`` (above it, the chord's point at ``height`` is what is bounded, so that a knot just above
    ``height`` cannot lie far sideways, with the chord to it through the placed object). The cone is
    narrower along the fingers' closing axis ``y_E`` of the place pose: ``d`` weighs that component by
    ``slope / finger_slope`` (the open fingers clear the object by about a centimetre there, along the
    fingers' width by far more). And the LAST retreat knot of each Release must have backed off:
    ``h - height >= 0`` (item 1: the cone alone is satisfied by retreat knots that stay at the place
    pose). The solver's bounds sit 0.1 mm inside, so the timed trajectory keeps them too."""

    name, unit = "retreat", "m"
    report_tol = 1e-5
    diagnosis_group = "retreat"
    formulation = {"casadi": "shared family rows (CasADi, per-knot kinematics mapped)", "drake": _CASADI_IN_DRAKE}
    SLACK = 0.005
    SOLVER_MARGIN = 1e-4

    def __init__(self, plan: Plan, height: float, slope: float, finger_slope: float | None = None):
        R = np.asarray(getattr(plan, "retreat", np.zeros((0, 2), int)), int).reshape(-1, 2)
        if height <= 0.0:
            R = R[:0]
        self.knots = R[:, 0].copy()
        self.p0 = plan.X_ref[R[:, 1], :3, 3].T.copy() if R.size else np.zeros((3, 0))
        self.u = -plan.X_ref[R[:, 1], :3, 2].T.copy() if R.size else np.zeros((3, 0))
        self.y = plan.X_ref[R[:, 1], :3, 1].T.copy() if R.size else np.zeros((3, 0))
        self.height, self.slope = float(height), float(slope)
        fs = self.slope if finger_slope is None else float(finger_slope)
        if fs <= 0.0 or self.slope <= 0.0:
            raise ValueError(f"retreat slopes must be > 0, got slope {slope}, finger slope {finger_slope}")
        self.finger_weight = self.slope / fs
        # per Release (its place knot), the position of its last retreat knot in self.knots
        self.last = np.array([int(np.flatnonzero(R[:, 1] == k0)[-1]) for k0 in np.unique(R[:, 1])], int)

    def evaluate(self, Q, sp) -> Rows:
        K = self.knots.size
        if K == 0:
            return no_rows()
        p, _ = sp.view(Q).fk(self.knots)
        e = p - ca.DM(self.p0)
        u = ca.DM(self.u)
        h = ca.sum1(e * u)
        r = e - ca.repmat(h, 3, 1) * u
        ry = ca.sum1(r * ca.DM(self.y))
        d = ca.sqrt(ca.sum1(r * r) + (self.finger_weight ** 2 - 1.0) * ry * ry + 1e-12)
        g = (self.slope * h + self.SLACK * ca.fmax(1.0, h / self.height) - d).T
        rise = (h[:, list(self.last)] - self.height).T
        m = self.last.size
        return Rows(ca.vertcat(g, rise), np.full(K + m, self.SOLVER_MARGIN), np.full(K + m, INF),
                    np.r_[self.knots, self.knots[self.last]], np.r_[np.zeros(K, int), np.ones(m, int)])

    def measure(self, g, lb, ub):
        return np.maximum(-g, 0.0), g


#: Every family class, in the order the diagnosis relaxes their groups (the pose group first).
FAMILY_CLASSES: tuple[type[Family], ...] = (
    KeyframePosition, KeyframeOrientation, PathPosition, PathOrientation, JointVelocity, JointAcceleration,
    HoldStill, RefinedKnot, Singularity, Torque, TableClearance, ObjectClearance, SelfClearance, JointPosition,
    Retreat)
#: family name -> unit
FAMILY_UNITS: dict[str, str] = {c.name: c.unit for c in FAMILY_CLASSES}
#: back-end -> family name -> how the back-end expresses it (the report's ``meta["formulation"]``)
FORMULATION: dict[str, dict[str, str]] = {
    be: {c.name: c.formulation[be] for c in FAMILY_CLASSES if be in c.formulation} for be in ("casadi", "drake")}
#: the families whose bounds depend on the knots' timing (:attr:`Family.timing_dependent`)
TIMING_FAMILIES: tuple[str, ...] = tuple(c.name for c in FAMILY_CLASSES if c.timing_dependent)


def build_families(problem: TransferProblem, plan: Plan, sp: SymbolicPanda) -> list[Family]:
    """All constraint families of ``problem`` for ``plan``, in the report's order."""
    lim = problem.panda_limits()
    L, tol = problem.limits, problem.tolerances
    return [
        JointPosition(plan, lim.q_min, lim.q_max, L.joint_margin),
        JointVelocity(plan, lim.dq_max, L.velocity_scale),
        JointAcceleration(plan, lim.ddq_max, L.acceleration_scale),
        HoldStill(plan),
        RefinedKnot(plan),
        KeyframePosition(plan, tol.keyframe_position),
        KeyframeOrientation(plan, tol.keyframe_rotation),
        PathPosition(plan, tol.path_position),
        PathOrientation(plan, tol.path_rotation),
        Singularity(plan, L.manipulability_min),
        Torque(plan, lim.tau_max, L.torque_margin),
        TableClearance(plan, sp, L.clearance),
        ObjectClearance(plan, sp, L.clearance),
        SelfClearance(plan, sp, L.clearance),
        Retreat(plan, L.retreat_height, L.retreat_slope, L.retreat_finger_slope),
    ]


def objective(Q, sp: SymbolicPanda, plan: Plan, *, w_position: float = 100.0, w_rotation: float = 1.0,
              w_smooth: float = 1.0, w_posture: float = 0.01):
    """Shape-keeping cost: the retargeted reference of the free knots (Transport, Rest, Delay) and the
    positions of the contact path knots (Grasp / Use / Release between their keyframes), plus joint
    smoothness (squared finite-difference velocity, weighted by the knot spacing) and a weak pull to the
    demonstrated posture.

    The path knots' own constraint only keeps them inside the path tolerance; without a pull to the
    reference, the cost would drive every one to the tolerance's edge, and along a press's normal that
    offset is force. They are pulled to the demonstration low-passed (:attr:`Plan.p_track`, so that a
    tool does not follow the hand's tremor as sampled at its knots), and their orientation only to
    within its tolerance."""
    free = plan.free
    tracked = np.union1d(free, plan.path)
    J = 0
    if tracked.size:
        p, _ = sp.view(Q).fk(tracked)
        p_track = plan.X_ref[:, :3, 3] if plan.p_track is None else plan.p_track
        J = J + w_position * ca.sumsqr(p - ca.DM(p_track[tracked].T))
    if free.size:
        _, R = sp.view(Q).fk(free)
        R_ref = np.concatenate([plan.X_ref[k, :3, :3] for k in free], axis=1)
        tr = ca.sum1(ca.reshape(ca.sum1(R * ca.DM(R_ref)), 3, free.size))
        J = J + w_rotation * ca.sum2(3.0 - tr)
    dt = np.diff(plan.t)
    D = (Q[:, 1:] - Q[:, :-1]) / ca.repmat(ca.DM(np.sqrt(dt)).T, 7, 1)
    J = J + w_smooth * ca.sumsqr(D) / max(plan.t[-1], 1e-9)
    J = J + w_posture * ca.sumsqr(Q - ca.DM(plan.q_demo.T)) / plan.n
    return J
