"""Constraint families: small classes with ONE evaluation hook, shared by the optimiser and the report.

Each family's :meth:`Family.evaluate` maps the knot configurations ``Q (7, N)`` rad — a CasADi ``MX``
expression inside a back-end, or numbers for the report — to rows ``g`` with bounds ``lb <= g <= ub`` and
the knot each row belongs to. :meth:`Family.measure` turns the rows into the family's physical unit
(violation > 0 means violated, margin the distance to the nearest bound). Nothing else decides what is
optimised or reported, so the two cannot drift apart.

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
* ``table_clearance``: m — arm spheres (outside contact segments) and the held object (while
  transported) above the table top by ``clearance``.
* ``object_clearance``: m — arm and held-object spheres away from every object the segment does not act
  on (vertical-cylinder bounds of the objects).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from tbbf_planner.transfer.kinematics import HAND_LINKS
from tbbf_planner.transfer.retarget import Plan

__all__ = ["Family", "Rows", "build_families", "evaluate_numeric", "objective", "FAMILY_UNITS"]

log = logging.getLogger(__name__)

INF = 1e20


@dataclass
class Rows:
    """Evaluated rows of one family: ``g (m,)`` (CasADi or numpy), ``lb, ub (m,)``, ``knot (m,)`` int,
    ``item (m,)`` int (joint, sphere or axis index, for 'where'), and for a clearance family ``other (m,)``
    the object each row keeps the sphere from (``None`` otherwise)."""

    g: object
    lb: np.ndarray
    ub: np.ndarray
    knot: np.ndarray
    item: np.ndarray
    other: np.ndarray | None = None


def _no_rows() -> Rows:
    """The rows of a family with nothing to constrain (no knots of its kind in the plan)."""
    ca = _ca()
    return Rows(ca.DM.zeros(0, 1), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros(0, int))


class Family:
    """A constraint family. Subclasses set ``name``, ``unit`` and implement :meth:`evaluate`."""

    name = "family"
    unit = "-"
    #: rows linear in Q (the Drake back-end passes them as linear constraints)
    linear = False
    #: satisfied when violation <= this (in ``unit``); solver tolerances leave tiny overshoots
    report_tol = 1e-6

    def evaluate(self, Q, sp) -> Rows:  # pragma: no cover - interface
        """Rows of this family for knot configurations ``Q (7, N)`` (CasADi MX/DM); ``sp`` is the
        :class:`tbbf_planner.transfer.kinematics.SymbolicPanda`."""
        raise NotImplementedError

    def measure(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(violation, margin)`` per row in ``unit`` from numeric rows."""
        viol = np.maximum(np.maximum(lb - g, g - ub), 0.0)
        margin = np.minimum(g - lb, ub - g)
        return viol, margin


def _ca():
    import casadi as ca

    return ca


class JointPosition(Family):
    name, unit, linear = "joint_position", "rad", True

    def __init__(self, plan: Plan, q_min, q_max, margin: float):
        self.n = plan.n
        self.lo = np.asarray(q_min) + margin
        self.hi = np.asarray(q_max) - margin

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        n = self.n
        return Rows(ca.vec(Q), np.tile(self.lo, n), np.tile(self.hi, n), np.repeat(np.arange(n), 7),
                    np.tile(np.arange(7), n))


class JointVelocity(Family):
    name, unit, linear = "joint_velocity", "rad/s", True

    def __init__(self, plan: Plan, dq_max, scale: float):
        self.dt = np.diff(plan.t)
        self.lim = np.asarray(dq_max) * scale
        self.n = plan.n

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        m = self.n - 1
        V = (Q[:, 1:] - Q[:, :-1]) / ca.repmat(ca.DM(self.dt).T, 7, 1)
        return Rows(ca.vec(V), np.tile(-self.lim, m), np.tile(self.lim, m), np.repeat(np.arange(m), 7),
                    np.tile(np.arange(7), m))


class JointAcceleration(Family):
    name, unit, linear = "joint_acceleration", "rad/s^2", True

    def __init__(self, plan: Plan, ddq_max, scale: float):
        self.dt = np.diff(plan.t)
        self.lim = np.asarray(ddq_max) * scale
        self.n = plan.n

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        m = self.n - 2
        if m <= 0:
            return _no_rows()
        dt = self.dt
        V = (Q[:, 1:] - Q[:, :-1]) / ca.repmat(ca.DM(dt).T, 7, 1)
        h = 0.5 * (dt[1:] + dt[:-1])
        A = (V[:, 1:] - V[:, :-1]) / ca.repmat(ca.DM(h).T, 7, 1)
        return Rows(ca.vec(A), np.tile(-self.lim, m), np.tile(self.lim, m), np.repeat(np.arange(1, m + 1), 7),
                    np.tile(np.arange(7), m))


def _joint_equalities(D, knots: np.ndarray) -> Rows:
    """Rows ``D = 0`` of a ``(7, m)`` joint difference, one column per knot of ``knots (m,)``."""
    m = len(knots)
    return Rows(_ca().vec(D), np.zeros(7 * m), np.zeros(7 * m), np.repeat(knots, 7), np.tile(np.arange(7), m))


class HoldStill(Family):
    name, unit, linear = "hold_still", "rad", True
    report_tol = 1e-5

    def __init__(self, plan: Plan):
        self.pairs = plan.hold_pairs

    def evaluate(self, Q, sp) -> Rows:
        if len(self.pairs) == 0:
            return _no_rows()
        return _joint_equalities(Q[:, list(self.pairs[:, 1])] - Q[:, list(self.pairs[:, 0])], self.pairs[:, 1])


class RefinedKnot(Family):
    """``q_m = (q_a + q_b) / 2`` for each :attr:`Plan.ties` triplet: a knot added between two Transport knots
    by the knot refinement lies on their chord, so the clearance rows at it bound the interval it splits
    (a free knot there would let the path jump past the object between it and its neighbours)."""

    name, unit, linear = "refined_knot", "rad", True
    report_tol = 1e-5

    def __init__(self, plan: Plan):
        self.ties = plan.ties

    def evaluate(self, Q, sp) -> Rows:
        if len(self.ties) == 0:
            return _no_rows()
        t = self.ties
        return _joint_equalities(Q[:, list(t[:, 1])] - 0.5 * (Q[:, list(t[:, 0])] + Q[:, list(t[:, 2])]), t[:, 1])


class PosePosition(Family):
    """``|p_WE(q_k) - p_ref_k|² <= tol²`` at the given knots (measured in m)."""

    unit = "m"

    def __init__(self, name: str, plan: Plan, knots: np.ndarray, tol: float):
        self.name = name
        self.knots = np.asarray(knots, dtype=int)
        self.p_ref = plan.X_ref[self.knots, :3, 3].T.copy()
        self.tol = float(tol)
        self.report_tol = 1e-6

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        K = self.knots.size
        if K == 0:
            return _no_rows()
        p, _ = sp.view(Q).fk(self.knots)
        e = p - ca.DM(self.p_ref)
        g = ca.sum1(e * e).T
        # the solver's bound sits 2 % inside the tolerance, so its own feasibility slack stays within it
        return Rows(g, np.full(K, -INF), np.full(K, (0.98 * self.tol) ** 2), self.knots, np.zeros(K, int))

    def measure(self, g, lb, ub):
        d = np.sqrt(np.maximum(g, 0.0))
        return np.maximum(d - self.tol, 0.0), self.tol - d


class PoseOrientation(Family):
    """``cos(angle(R_ref_kᵀ R_WE(q_k))) >= cos(tol)`` at the given knots (measured in rad)."""

    unit = "rad"

    def __init__(self, name: str, plan: Plan, knots: np.ndarray, tol: float):
        self.name = name
        self.knots = np.asarray(knots, dtype=int)
        self.R_ref = np.concatenate([plan.X_ref[k, :3, :3] for k in self.knots], axis=1) if self.knots.size \
            else np.zeros((3, 0))
        self.tol = float(tol)
        self.report_tol = 1e-5

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        K = self.knots.size
        if K == 0:
            return _no_rows()
        _, R = sp.view(Q).fk(self.knots)
        tr = ca.sum1(ca.reshape(ca.sum1(R * ca.DM(self.R_ref)), 3, K)).T
        g = 0.5 * (tr - 1.0)
        return Rows(g, np.full(K, np.cos(0.98 * self.tol)), np.full(K, INF), self.knots, np.zeros(K, int))

    def measure(self, g, lb, ub):
        ang = np.arccos(np.clip(g, -1.0, 1.0))
        return np.maximum(ang - self.tol, 0.0), self.tol - ang


class Singularity(Family):
    name, unit = "singularity", "-"
    report_tol = 1e-6

    def __init__(self, plan: Plan, w_min: float):
        self.n = plan.n
        self.w_min = float(w_min)
        #: knot mask for a solver (None: all knots; the report always uses all)
        self.active: np.ndarray | None = None

    def evaluate(self, Q, sp) -> Rows:
        ks = np.arange(self.n) if self.active is None else np.flatnonzero(self.active)
        if ks.size == 0:
            return Rows(_ca().DM.zeros(0, 1), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros(0, int))
        g = sp.view(Q).manipulability_sq(ks).T
        # the solver's bound sits 1 % inside the limit, so its feasibility slack on w² stays within it
        return Rows(g, np.full(ks.size, (1.01 * self.w_min) ** 2), np.full(ks.size, INF), ks, np.zeros(ks.size, int))

    def measure(self, g, lb, ub):
        w = np.sqrt(np.maximum(g, 0.0))
        return np.maximum(self.w_min - w, 0.0), w - self.w_min


class Torque(Family):
    name, unit = "torque", "N*m"
    report_tol = 1e-4

    def __init__(self, plan: Plan, tau_max, margin: float):
        self.n = plan.n
        self.lim = np.asarray(tau_max) * (1.0 - margin)
        self.w = plan.wrench_W.T.copy()
        #: knot mask for a solver (None: all knots; the report always uses all)
        self.active: np.ndarray | None = None

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        ks = np.arange(self.n) if self.active is None else np.flatnonzero(self.active)
        n = ks.size
        if n == 0:
            return _no_rows()
        tau = sp.view(Q).torque(ks, ca.DM(self.w[:, ks]))
        return Rows(ca.vec(tau), np.tile(-self.lim, n), np.tile(self.lim, n), np.repeat(ks, 7),
                    np.tile(np.arange(7), n))


@dataclass(frozen=True)
class CentreMap:
    """Sphere centres at some knots as LINEAR functions of the knots' chain vectors ``y_k``
    (:attr:`SymbolicPanda.knot_chain`): an arm sphere's centre is three entries of ``y_k``, a held-object
    sphere's ``c = p_WE + R_WE p_ES``. Coordinate ``i`` of centre ``m`` is
    ``sum_t coef[m, i, t] * y_(knot[m])[index[m, i, t]]``.

    The clearance families evaluate only the centres their (active) rows need, as one sparse linear map
    of the chain vectors — a single product in a solver's expression graph, whose derivative is the
    constant map — and numbers with the same sums in numpy."""

    radius: np.ndarray  # (M,)
    knot: np.ndarray  # (M,)
    item: np.ndarray  # (M,) arm spheres 0..S-1, held-object spheres S..
    index: np.ndarray  # (M, 3, 4)
    coef: np.ndarray  # (M, 3, 4)

    @property
    def size(self) -> int:
        return int(self.radius.size)

    @staticmethod
    def concat(maps) -> "CentreMap":
        return CentreMap(*(np.concatenate([getattr(m, f) for m in maps]) for f in
                           ("radius", "knot", "item", "index", "coef")))

    def centres(self, view, cols=None, coords=(0, 1, 2)):
        """Coordinates ``coords`` of the centres ``cols`` (default: all) at the knot kinematics of
        ``view`` (a :class:`KnotView`): ``(len(coords), len(cols))``, numpy for numbers, else CasADi."""
        ca = _ca()
        cols = np.arange(self.size) if cols is None else np.asarray(cols, int)
        coords = list(coords)
        Y = view.chain()
        ny = int(Y.shape[0])
        flat = self.knot[cols][:, None, None] * ny + self.index[cols][:, coords, :]  # (K, c, 4)
        coef = self.coef[cols][:, coords, :]
        if isinstance(Y, ca.DM):
            from tbbf_planner.transfer.kinematics import _as_numpy

            Yf = _as_numpy(Y).ravel(order="F")
            out = coef[:, :, 0] * Yf[flat[:, :, 0]]
            multi = np.flatnonzero((coef[:, 0, 1:] != 0.0).any(axis=1))  # held-object spheres
            if multi.size:
                out[multi] += (coef[multi, :, 1:] * Yf[flat[multi, :, 1:]]).sum(axis=2)
            return out.T
        nz = coef != 0.0
        row = np.broadcast_to(np.arange(cols.size * len(coords)).reshape(cols.size, len(coords), 1), flat.shape)
        M = ca.DM.triplet(row[nz].tolist(), flat[nz].tolist(), coef[nz].tolist(), cols.size * len(coords),
                          int(Y.numel()))
        return ca.reshape(ca.mtimes(M, ca.vec(Y)), len(coords), cols.size)


def _centre_map(sp, plan: Plan, knots: np.ndarray, arm_mask: np.ndarray | None) -> CentreMap:
    """The :class:`CentreMap` of the arm spheres (those of ``arm_mask``, default all) at ``knots``,
    knot-major, followed by the spheres of the object held at each of them (``plan.held``)."""
    S = sp.n_spheres
    knots = np.asarray(knots, int)
    K = knots.size
    sel = np.arange(S) if arm_mask is None else np.flatnonzero(arm_mask)
    m = K * sel.size
    index = np.zeros((m, 3, 4), int)
    coef = np.zeros((m, 3, 4))
    # sphere s of a knot: rows 12 + 3 s .. 12 + 3 s + 2 of its chain vector
    index[:, :, 0] = 12 + 3 * np.tile(sel, K)[:, None] + np.arange(3)[None, :]
    coef[:, :, 0] = 1.0
    maps = [CentreMap(np.tile(sp.sphere_radii[sel], K), np.repeat(knots, sel.size), np.tile(sel, K), index, coef)]
    hk = [int(k) for k in knots if plan.held[k].shape[0]]
    if hk:
        Hs = [plan.held[k] for k in hk]
        counts = np.array([H.shape[0] for H in Hs])
        H = np.concatenate(Hs)
        h = H.shape[0]
        # c_i = p_i + sum_j R_ij h_j: p at rows 0..2, R column-major at rows 3..11 (R_ij at 3 + 3 j + i)
        idx = np.broadcast_to(np.arange(3)[:, None] + np.array([0, 3, 6, 9])[None, :], (h, 3, 4)).copy()
        cf = np.ones((h, 3, 4))
        cf[:, :, 1:] = H[:, None, :3]
        item = S + np.arange(h) - np.repeat(np.cumsum(counts) - counts, counts)
        maps.append(CentreMap(H[:, 3].copy(), np.repeat(hk, counts), item, idx, cf))
    return CentreMap.concat(maps)


def _centres(Q, sp, plan: Plan, knots: np.ndarray, arm_mask: np.ndarray | None):
    """Sphere centres ``C (3, M)`` and radii ``(M,)``, knot ``(M,)`` and sphere id ``(M,)`` (arm spheres
    0..S-1, held-object spheres S..) for the listed knots (see :func:`_centre_map`); ``C`` is numpy for a
    numeric ``Q``."""
    cm = _centre_map(sp, plan, knots, arm_mask)
    return cm.centres(sp.view(Q)), cm.radius, cm.knot, cm.item


def _prism_gap(ops, cx, cy, cz, O, r):
    """Distance of sphere centres ``(cx, cy, cz)`` to flat-topped prisms over rounded rectangles, minus
    the spheres' radii ``r``: ``O`` the prisms' 8 parameter rows (x, y, cos yaw, sin yaw, inner half-side
    x, inner half-side y, corner, height; see :class:`ObjectClearance`). ``ops`` gives ``sqrt``, ``fmax``,
    ``fmin``: CasADi's for the solver, numpy's for numbers — one formula for both.

    In the prism's frame (u, v), q = |(u, v)| - inner half-sides; the signed distance to the rounded
    rectangle is |max(q, 0)| + min(max(q), 0) - corner (a cylinder: inner half-sides 0, the radial excess).
    With the vertical excess b over the top: outside, the Euclidean distance from the two excesses (C1
    wherever it is positive, which is where the bound lies); inside, the larger (negative) excess, so that
    a solver is pushed out."""
    sqrt, fmax, fmin = ops
    dx = cx - O[0]
    dy = cy - O[1]
    u = O[2] * dx + O[3] * dy
    v = O[2] * dy - O[3] * dx
    qx = sqrt(u * u + 1e-12) - O[4]
    qy = sqrt(v * v + 1e-12) - O[5]
    qxp, qyp = fmax(qx, 0), fmax(qy, 0)
    a = sqrt(qxp * qxp + qyp * qyp + 1e-18) - 1e-9 + fmin(fmax(qx, qy), 0) - O[6]
    b = cz - O[7]
    ap, bp = fmax(a, 0), fmax(b, 0)
    return sqrt(ap * ap + bp * bp + 1e-18) - 1e-9 + fmin(fmax(a, b), 0) - r


class TableClearance(Family):
    name, unit = "table_clearance", "m"
    report_tol = 1e-5
    #: ``active`` masks the rows themselves (see :meth:`CasadiBackend._family_rows`)
    row_active = True

    def __init__(self, plan: Plan, sp, clearance: float):
        self.plan = plan
        self.clearance = float(clearance)
        self.hand = np.array([s.link in ("panda_hand", "panda_link7") for s in sp.sphere_list])
        self.finger = np.array([s.link in HAND_LINKS and s.link != "panda_hand" for s in sp.sphere_list])
        self.active: np.ndarray | None = None

    def _rows_map(self, sp) -> tuple[CentreMap, np.ndarray]:
        """The centres of this family's rows, in row order, and each row's lower bound."""
        plan = self.plan
        maps, lb = [], []
        free = np.flatnonzero(plan.hand_vs_table)
        contact = np.flatnonzero(~plan.hand_vs_table)
        # at contact knots (Grasp, Use, Release) the hand works close to the table: the other arm spheres
        # keep the clearance, the hand's and link 7's may come down to the table but not into it (a
        # demonstration whose hand went into the table - a flip about the hand's own x axis - fails here);
        # the fingers are not checked there (they may press on the table around a flat object)
        arm = ~self.hand & ~self.finger
        for knots, mask, clear in ((free, None, self.clearance), (contact, arm, self.clearance),
                                   (contact, self.hand, 0.0)):
            if len(knots) == 0:
                continue
            cm = _centre_map(sp, _NoHeld(plan) if mask is not None else plan, knots, mask)
            keep = np.flatnonzero((cm.item < sp.n_spheres) | plan.held_vs_table[cm.knot])
            if keep.size == 0:
                continue
            maps.append(CentreMap(*(getattr(cm, f)[keep] for f in ("radius", "knot", "item", "index", "coef"))))
            lb.append(np.full(keep.size, clear))
        if not maps:
            return CentreMap(np.zeros(0), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3, 4), int),
                             np.zeros((0, 3, 4))), np.zeros(0)
        return CentreMap.concat(maps), np.concatenate(lb)

    def evaluate(self, Q, sp) -> Rows:
        """Sphere heights over the table less their radii; ``active`` (a mask over every row) optionally
        restricts the rows computed (a solver's active set)."""
        ca = _ca()
        key = id(sp)
        if getattr(self, "_map_key", None) != key:
            self._map, self._lb = self._rows_map(sp)
            self._map_key = key
        cm, lb = self._map, self._lb
        sel = np.arange(cm.size) if self.active is None else np.flatnonzero(self.active)
        z = cm.centres(sp.view(Q), sel, coords=(2,))
        g = z[0] - cm.radius[sel] if isinstance(z, np.ndarray) else (z - ca.DM(cm.radius[sel]).T).T
        return Rows(g, lb[sel], np.full(sel.size, INF), cm.knot[sel], cm.item[sel])


class _NoHeld:
    """A plan view without held objects (contact knots: the held object touches the target)."""

    def __init__(self, plan: Plan):
        self._plan = plan
        self.held = tuple(np.zeros((0, 4)) for _ in plan.held)


class ObjectClearance(Family):
    """Sphere-to-object distances ``>= clearance``; ``active`` optionally restricts the rows passed to a
    solver (pairs far from any obstacle at the warm start); the report evaluates every pair."""

    name, unit = "object_clearance", "m"
    report_tol = 1e-5

    def __init__(self, plan: Plan, sp, clearance: float):
        self.plan = plan
        self.clearance = float(clearance)
        self.hand = np.array([s.link in HAND_LINKS for s in sp.sphere_list])
        #: spheres rigid with the TCP: the hand, the fingers and the link-7 flange they sit on
        self.wrist = self.hand | np.array([s.link == "panda_link7" for s in sp.sphere_list])
        self.active: np.ndarray | None = None
        # in contact (Grasp / Use / Release, and a transport's end knots) the hand and the held object
        # follow the object-relative keyframes and path, close to what they act on: the arm links keep the
        # clearance there, the hand and fingers must only stay out of the other objects (lower bound 0:
        # a leaning grasp's hand went 2 cm into a can beside the block when the hand was not checked)
        knots = np.array([k for k in range(plan.n) if plan.obstacles[k]], dtype=int)
        free = knots[plan.held_vs_table[knots] | (plan.hand_vs_table[knots] & np.array(
            [plan.held[k].shape[0] == 0 for k in knots], bool))]
        self._knots, self._free = knots, free
        self.contact = np.zeros(plan.n, bool)
        self.contact[np.setdiff1d(knots, free)] = True
        # per knot, its obstacles as rows (x, y, cos yaw, sin yaw, half-side x - corner, half-side y -
        # corner, corner, height), padded: the pairs are built vectorised
        self._n_obs = np.array([len(o) for o in plan.obstacles], int)
        self._obs = np.zeros((plan.n, max(1, int(self._n_obs.max(initial=0))), 8))
        self._names = np.full(self._obs.shape[:2], "", dtype=object)
        rows_of: dict[int, tuple] = {}  # per distinct obstacle tuple (knots share them): its rows, names
        for k, obs in enumerate(plan.obstacles):
            if not obs:
                continue
            key = id(obs)
            if key not in rows_of:
                rows_of[key] = (np.array([(o.xy[0], o.xy[1], math.cos(o.yaw), math.sin(o.yaw), o.half[0] - o.corner,
                                           o.half[1] - o.corner, o.corner, o.height) for o in obs]),
                                np.array([o.name for o in obs], dtype=object))
            R, names = rows_of[key]
            self._obs[k, :len(obs)] = R
            self._names[k, :len(obs)] = names

    def evaluate(self, Q, sp) -> Rows:
        ca = _ca()
        plan = self.plan
        knots, free = self._knots, self._free
        if knots.size == 0:
            return _no_rows()
        contact = np.flatnonzero(self.contact)
        key = id(sp)
        if getattr(self, "_map_key", None) != key:
            groups = [(g_, lb_) for g_, lb_ in (
                (_centre_map(sp, plan, free, None) if free.size else None, self.clearance),
                (_centre_map(sp, _NoHeld(plan), contact, ~self.hand) if contact.size else None, self.clearance),
                (_centre_map(sp, _NoHeld(plan), contact, self.hand) if contact.size else None, 0.0))
                if g_ is not None]
            cm = CentreMap.concat([g_ for g_, _ in groups])
            lb_c = np.concatenate([np.full(g_.size, lb_) for g_, lb_ in groups])
            # pairs (centre m, obstacle j of its knot), centre-major
            counts = self._n_obs[cm.knot]
            cols = np.repeat(np.arange(cm.size), counts)
            jj = np.arange(cols.size) - np.repeat(np.cumsum(counts) - counts, counts)
            self._pairs = (cm, lb_c, cols, self._obs[cm.knot[cols], jj], self._names[cm.knot[cols], jj])
            self._map_key = key
        cm, lb_c, cols, O_all, names_all = self._pairs
        kn, ids, r = cm.knot, cm.item, cm.radius
        sel = np.arange(cols.size) if self.active is None else np.flatnonzero(self.active)
        cols_a, O, names = cols[sel], O_all[sel], names_all[sel]
        view = sp.view(Q)
        # numbers: every centre once, then the pairs' columns; symbols: the active pairs' centres only
        Cs = cm.centres(view)[:, cols_a] if isinstance(view.chain(), ca.DM) else cm.centres(view, cols_a)
        if isinstance(Cs, np.ndarray):
            d = _prism_gap((np.sqrt, np.maximum, np.minimum), Cs[0], Cs[1], Cs[2], O.T, r[cols_a])
        else:
            # each column of the pair table once as a row DM (numpy -> DM costs ~50 ns an entry)
            rows_O = [ca.DM(np.ascontiguousarray(O[:, i])).T for i in range(8)]
            d = _prism_gap((ca.sqrt, ca.fmax, ca.fmin), Cs[0, :], Cs[1, :], Cs[2, :], rows_O,
                           ca.DM(r[cols_a]).T).T
        m = sel.size
        return Rows(d, lb_c[cols_a], np.full(m, INF), kn[cols_a], ids[cols_a], names)

    def keyframe_fixed(self, rows: Rows) -> np.ndarray:
        """Which of ``rows`` (this family's) belong to spheres the contact keyframes fix: the hand's, the
        fingers' and link 7's at Grasp / Use / Release knots. No posture of the arm moves them; only
        another grasp (a symmetry turn of the object) can."""
        S = self.wrist.size
        it = np.asarray(rows.item, int)
        return self.contact[rows.knot] & (it < S) & self.wrist[np.minimum(it, S - 1)]


@dataclass(frozen=True)
class _IntervalPlan:
    """The sample configurations between knots as knots of their own, for :func:`interval_clearance`:
    each sample carries its interval's obstacles and held object (those of the interval's first knot, in
    the same segment) and is checked as fully as both of its knots are."""

    obstacles: tuple
    held: tuple
    held_vs_table: np.ndarray
    hand_vs_table: np.ndarray

    @property
    def n(self) -> int:
        return len(self.obstacles)


def interval_clearance(plan: Plan, sp, Q: np.ndarray, clearance: float,
                       samples: tuple[float, ...] = (0.25, 0.5, 0.75), max_step: float | None = None) -> np.ndarray:
    """Clearance BETWEEN the knots: ``(N - 1,)`` m, per interval ``(k, k + 1)`` of a Transport the
    smallest sphere-to-object and sphere-to-table distance (less the row's lower bound, plus
    ``clearance``) at the configurations ``(1 - s) q_k + s q_(k+1)`` (``inf`` where the interval is not
    checked: another segment type, or the knots in different segments).

    :class:`ObjectClearance` and :class:`TableClearance` bound the distances at the knots only, and a
    Transport's knots can lie 15-20 cm of hand travel apart in a new layout, so a path that clears an
    object at every knot can cut through it between two - or, with the wrist turning 1.6 rad in the first
    interval after a grasp near the table, take the held block through the table. The rows are the
    families' own, evaluated at the samples.

    ``max_step`` (m): an interval whose farthest-moving sphere (arm or held object) travels ``D`` between
    its knots is sampled evenly at ``max(len(samples), ceil(D / max_step) - 1)`` interior points instead,
    so that no sphere moves much more than ``max_step`` between two samples (the distance is 1-Lipschitz
    in a sphere's centre: the chord's minimum is then at most about ``max_step / 2`` below the samples').
    Three fixed samples missed a held block swinging 1.3 rad of joint motion through a soda can between
    the 0.75 sample and the knot (the simulated block hit the can)."""
    from tbbf_planner.transfer.retarget import TRANSPORT

    Q = np.asarray(Q, dtype=float)
    out = np.full(max(plan.n - 1, 0), np.inf)
    seg_of = plan.segments
    ks = [k for k in range(plan.n - 1) if plan.seg[k] == plan.seg[k + 1]
          and seg_of[plan.seg[k]].therblig in TRANSPORT]
    if not ks:
        return out
    ks_a = np.asarray(ks, int)
    m = np.full(ks_a.size, len(samples))
    if max_step is not None and max_step > 0.0:
        m = np.maximum(m, np.ceil(_sphere_travel(plan, sp, Q, ks_a) / max_step).astype(int) - 1)
    fixed = m == len(samples)
    pos = np.repeat(ks_a, m)
    s = np.concatenate([np.asarray(samples, float) if f else np.arange(1, mi + 1) / (mi + 1.0)
                        for f, mi in zip(fixed, m)])
    Qv = (1.0 - s)[:, None] * Q[pos] + s[:, None] * Q[pos + 1]
    np.minimum.at(out, pos, sample_clearance(plan, sp, Qv, pos, clearance))
    return out


def _sphere_travel(plan: Plan, sp, Q: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """m, per knot interval ``(k, k + 1)`` of ``ks``: the largest distance any arm sphere centre, or any
    sphere of the object held at ``k``, moves between the two knots (straight-line, end to end)."""
    ca = _ca()
    Qa = np.asarray(Q, float)
    Y = np.asarray(sp.mapped("knot_chain", 2 * ks.size)(ca.DM(np.vstack([Qa[ks], Qa[ks + 1]]).T)))
    Ya, Yb = Y[:, :ks.size], Y[:, ks.size:]
    S = sp.n_spheres
    Pa = Ya[12:12 + 3 * S].T.reshape(-1, S, 3)
    Pb = Yb[12:12 + 3 * S].T.reshape(-1, S, 3)
    D = np.linalg.norm(Pa - Pb, axis=2).max(axis=1)
    for j, k in enumerate(ks):
        H = plan.held[k]
        if H.shape[0]:
            ca_ = Ya[0:3, j][:, None] + Ya[3:12, j].reshape(3, 3, order="F") @ H[:, :3].T
            cb_ = Yb[0:3, j][:, None] + Yb[3:12, j].reshape(3, 3, order="F") @ H[:, :3].T
            D[j] = max(D[j], float(np.linalg.norm(ca_ - cb_, axis=0).max()))
    return D


def sample_clearance(plan: Plan, sp, Qv: np.ndarray, pos: np.ndarray, clearance: float) -> np.ndarray:
    """m, per configuration ``Qv (M, 7)`` lying in the knot interval that starts at knot ``pos (M,)``,
    its smallest distance to the table and the objects of that interval (and its held object's), as a
    distance against the full ``clearance``: ``>= clearance`` is clear; rows with a lower bound of 0 (the
    hand near a contact) count ``clearance`` less tight. ``inf`` where nothing is checked. The rows are the
    clearance families' own (:func:`interval_clearance` samples the joint-space chords; the retiming
    the cubic it times)."""
    Qv = np.asarray(Qv, dtype=float).reshape(-1, 7)
    pos = np.asarray(pos, int)
    out = np.full(Qv.shape[0], np.inf)
    if pos.size == 0:
        return out
    nxt = np.minimum(pos + 1, plan.n - 1)
    vplan = _IntervalPlan(tuple(plan.obstacles[k] for k in pos), tuple(plan.held[k] for k in pos),
                          plan.held_vs_table[pos] & plan.held_vs_table[nxt],
                          plan.hand_vs_table[pos] & plan.hand_vs_table[nxt])
    fams = [TableClearance(vplan, sp, clearance)]
    if any(vplan.obstacles):
        fams.append(ObjectClearance(vplan, sp, clearance))
    for fam in fams:
        g, rows = evaluate_numeric(fam, Qv, sp)
        if rows.knot.size == 0:
            continue
        np.minimum.at(out, rows.knot, np.asarray(g, float).ravel() - rows.lb + clearance)
    return out


class Retreat(Family):
    """After a Release the hand backs off the placed object along its approach axis: at each retreat
    knot ``k`` of :attr:`Plan.retreat` (its Release's last knot ``k0``), with ``u = -z_E`` the retreat
    direction of the reference place pose (up, for a hand that points down), ``h`` the TCP's travel along
    ``u`` from the reference place position and ``d`` its distance from that line,
    ``slope h + slack max(1, h / height) - d >= 0``: the knot inside a cone about ``u`` whose chord from
    the place position keeps within ``slope h + slack`` of the line until the TCP has backed off
    ``height`` (above it, the chord's point at ``height`` is what is bounded: a knot merely required to be
    in the cone OR above ``height`` was put just above it, 2.3 cm sideways, and the path to it swept a
    finger through a standing block). The cone is narrower along the fingers' closing axis ``y_E`` of the
    place pose: ``d`` weighs that component by ``slope / finger_slope`` (the open fingers clear the object
    by about a centimetre there, along the fingers' width by far more). And the LAST retreat knot of each
    Release must have backed off: ``h - height >= 0`` (item 1; without it the solver kept every retreat
    knot at the place pose, inside the cone, and left diagonally downwards through the block it had
    just placed). The solver's bounds sit 0.1 mm inside, so the timed trajectory keeps them too."""

    name, unit = "retreat", "m"
    report_tol = 1e-5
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
        ca = _ca()
        K = self.knots.size
        if K == 0:
            return _no_rows()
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


FAMILY_UNITS = {"joint_position": "rad", "joint_velocity": "rad/s", "joint_acceleration": "rad/s^2",
                "hold_still": "rad", "refined_knot": "rad", "keyframe_position": "m", "keyframe_orientation": "rad",
                "path_position": "m", "path_orientation": "rad", "singularity": "-", "torque": "N*m",
                "table_clearance": "m", "object_clearance": "m", "retreat": "m"}


def build_families(problem, plan: Plan, sp) -> list[Family]:
    """All constraint families of ``problem`` for ``plan``."""
    lim = problem.panda_limits()
    L, tol = problem.limits, problem.tolerances
    return [
        JointPosition(plan, lim.q_min, lim.q_max, L.joint_margin),
        JointVelocity(plan, lim.dq_max, L.velocity_scale),
        JointAcceleration(plan, lim.ddq_max, L.acceleration_scale),
        HoldStill(plan),
        RefinedKnot(plan),
        PosePosition("keyframe_position", plan, plan.keyframes, tol.keyframe_position),
        PoseOrientation("keyframe_orientation", plan, plan.keyframes, tol.keyframe_rotation),
        PosePosition("path_position", plan, plan.path, tol.path_position),
        PoseOrientation("path_orientation", plan, plan.path, tol.path_rotation),
        Singularity(plan, L.manipulability_min),
        Torque(plan, lim.tau_max, L.torque_margin),
        TableClearance(plan, sp, L.clearance),
        ObjectClearance(plan, sp, L.clearance),
        Retreat(plan, L.retreat_height, L.retreat_slope, L.retreat_finger_slope),
    ]


_LAST_Q: list = [None, None]  # (key, DM) of the last numeric Q: families evaluated on it share one KnotView


def evaluate_numeric(family: Family, Q: np.ndarray, sp) -> tuple[np.ndarray, Rows]:
    """Numeric rows of ``family`` at ``Q (N, 7)`` rad: ``(g (m,), rows)``.

    The same ``Q`` (by value) is handed to every family as the same ``DM``, so the knots' kinematics are
    computed once for all of them; a family evaluated again at the same ``Q`` and active set (the report,
    then the active-set check) returns its previous rows."""
    ca = _ca()
    Qa = np.ascontiguousarray(np.asarray(Q, dtype=float))
    key = (Qa.shape, hash(Qa.tobytes()))
    if _LAST_Q[0] != key:
        _LAST_Q[0], _LAST_Q[1] = key, ca.DM(Qa.T)
    active = getattr(family, "active", None)
    fkey = (key, None if active is None else hash(np.asarray(active).tobytes()), id(sp))
    cached = getattr(family, "_numeric_cache", None)
    if cached is not None and cached[0] == fkey:
        return cached[1], cached[2]
    rows = family.evaluate(_LAST_Q[1], sp)
    g = np.asarray(rows.g if isinstance(rows.g, np.ndarray) else ca.DM(rows.g), dtype=float).ravel()
    family._numeric_cache = (fkey, g, rows)
    return g, rows


def objective(Q, sp, plan: Plan, *, w_position: float = 100.0, w_rotation: float = 1.0,
              w_smooth: float = 1.0, w_posture: float = 0.01):
    """Shape-keeping cost: the retargeted reference of the free knots (Transport, Rest, Delay) and the
    positions of the contact path knots (Grasp / Use / Release between their keyframes), plus joint smoothness (squared
    finite-difference velocity, weighted by the knot spacing) and a weak pull to the demonstrated posture.

    The path knots' own constraint only keeps them inside the path tolerance; without a pull to the
    reference, the cost drove every one to the tolerance's edge, and along a press's normal that 2 mm is
    force: the simulated stamp's press peaked at 48-54 N against the demonstration's 35 N (paper stamping
    sim layouts 0, 4, 5); held to the reference, at 41-43 N. They are pulled to the demonstration
    low-passed (:attr:`Plan.p_track`), and their orientation only to within its tolerance: held to
    the raw demonstration, positions and turns, a rolling pin followed the hand's tremor as sampled at
    its knots and bounced on the board."""
    ca = _ca()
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
