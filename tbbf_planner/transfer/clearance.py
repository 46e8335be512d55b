"""The clearance families: the arm's collision spheres (and those of the object it holds) kept above the
table and away from the objects, at the knots, and the same rows sampled between the knots.

* ``table_clearance``: m — arm spheres (outside contact segments) and the held object (while
  transported) above the table top by ``clearance``; the held object at the other knots it is held at
  (a transport's ends, a Use, a Release) no lower than the retargeted reference puts it
  (:func:`held_table_floors`).
* ``object_clearance``: m — arm and held-object spheres away from every object the segment does not act
  on (rounded-rectangle prisms of the objects), and the held object's spheres away from the robot's own
  base column (:data:`BASE_COLUMN`), which the arm spheres do not model. A Use's target with a held tool
  is an obstacle too, with a floor at the reference's own depth for the spheres rigid with the hand
  (:attr:`Plan.use_target`).

Both read the sphere centres through one sparse linear map of the knots' chain vectors
(:class:`CentreMap`); numbers take a numpy path through the same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from tbbf_planner.transfer.family import INF, Family, NumericCache, Rows, evaluate_numeric, no_rows
from tbbf_planner.transfer.kinematics import HAND_LINKS, SymbolicPanda
from tbbf_planner.transfer.retarget import TRANSPORT, Obstacle, Plan

__all__ = ["BASE_COLUMN", "TABLE", "CentreMap", "ObjectClearance", "TableClearance", "WristGap", "chord_shortfalls",
           "held_table_floors", "interval_clearance", "sample_clearance", "wrist_gaps"]

#: m, beyond the clearance: the sphere-object pairs of the object-clearance family given to the solver are
#: those this close at the warm start (the rest join the active set where a solve comes near them)
OBJECT_MARGIN = 0.06
#: The robot's base column as an obstacle of the held object (in the base frame, W). It holds the collision
#: geometry of ``panda_link0`` (spheres of 0.09 m at x = -0.06 / -0.09 m, z = 0.06 m), of ``panda_link1``
#: (a capsule of 0.09 m about the base's z axis up to z = 0.283 m: coaxial with joint 1, so fixed in W) and
#: the top of ``panda_link2`` (spheres of 0.09 m about the shoulder at z = 0.333 m): x in [-0.18, 0.09] m,
#: y in [-0.09, 0.09] m, up to z = 0.423 m. The arm's sphere model starts at link 3 (the lower links never
#: come near an object on the table), but a carried tool does: a 32-cm rolling pin or a brush carried past
#: the base goes through the column, which the simulation's geometry does not let it.
BASE_COLUMN = Obstacle("robot_base", np.array([-0.045, 0.0]), np.array([0.135, 0.09]), 0.0, 0.09, 0.423)
_BASE_ROW = np.array([BASE_COLUMN.xy[0], BASE_COLUMN.xy[1], 1.0, 0.0, BASE_COLUMN.half[0] - BASE_COLUMN.corner,
                      BASE_COLUMN.half[1] - BASE_COLUMN.corner, BASE_COLUMN.corner, BASE_COLUMN.height])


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
        cols = np.arange(self.size) if cols is None else np.asarray(cols, int)
        coords = list(coords)
        Y = view.chain()
        ny = int(Y.shape[0])
        flat = self.knot[cols][:, None, None] * ny + self.index[cols][:, coords, :]  # (K, c, 4)
        coef = self.coef[cols][:, coords, :]
        if isinstance(Y, ca.DM):
            Yf = view.numpy(Y).ravel(order="F")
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
    """Sphere heights over the table top less their radii ``>= clearance`` (0 for the hand and link 7 at
    contact knots, where the fingers are not checked)."""

    name, unit = "table_clearance", "m"
    report_tol = 1e-5
    row_mask = "rows"
    diagnosis_group = "table_clearance"
    prune = {"casadi": ("abs", 0.10), "drake": ("abs", 0.10)}
    formulation = {
        "casadi": "shared family rows (CasADi sphere model), active set",
        "drake": ("NOT Drake's MinimumDistanceLowerBoundConstraint: the shared sphere-vs-table rows evaluated by "
                  "CasADi, one Drake constraint per knot (the table is not in the optimisation plant)")}

    def __init__(self, plan: Plan, sp: SymbolicPanda, clearance: float):
        self.plan = plan
        self.clearance = float(clearance)
        self.hand = np.array([s.link in ("panda_hand", "panda_link7") for s in sp.sphere_list])
        self.finger = np.array([s.link in HAND_LINKS and s.link != "panda_hand" for s in sp.sphere_list])

    def _rows_map(self, sp) -> tuple[CentreMap, np.ndarray]:
        """The centres of this family's rows, in row order, and each row's lower bound."""
        plan = self.plan
        maps, lb = [], []
        free = np.flatnonzero(plan.hand_vs_table)
        contact = np.flatnonzero(~plan.hand_vs_table)
        # at contact knots (Grasp, Use, Release) the hand works close to the table: the other arm spheres
        # keep the clearance, the hand's and link 7's may come down to the table but not into it (a
        # demonstration whose hand goes into the table fails here); the fingers are not checked there
        # (they may press on the table around a flat object)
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
        # the held object where it need not keep the clearance (a transport's ends, a Use, a Release): no
        # lower than the reference puts it (a lifted tool does not sink back onto the table after its grasp)
        floors = getattr(plan, "held_floor", None)
        floors = held_table_floors(plan, self.clearance) if floors is None else floors
        hk = np.array([k for k in range(plan.n) if floors[k] is not None and not plan.held_vs_table[k]], int)
        if hk.size:
            cm = _centre_map(sp, plan, hk, np.zeros(sp.n_spheres, bool))
            maps.append(cm)
            lb.append(np.concatenate([floors[k] for k in hk]))
        if not maps:
            return CentreMap(np.zeros(0), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3, 4), int),
                             np.zeros((0, 3, 4))), np.zeros(0)
        cm = CentreMap.concat(maps)
        return cm, _lifted(plan, np.concatenate(lb), cm.knot, cm.item, np.full(cm.size, TABLE, dtype=object))

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:
        """Sphere heights over the table less their radii; ``active`` (a mask over every row) optionally
        restricts the rows computed (a solver's active set)."""
        key = id(sp)
        if getattr(self, "_map_key", None) != key:
            self._map, self._lb = self._rows_map(sp)
            self._map_key = key
        cm, lb = self._map, self._lb
        sel = np.arange(cm.size) if active is None else np.flatnonzero(active)
        z = cm.centres(sp.view(Q), sel, coords=(2,))
        g = z[0] - cm.radius[sel] if isinstance(z, np.ndarray) else (z - ca.DM(cm.radius[sel]).T).T
        return Rows(g, lb[sel], np.full(sel.size, INF), cm.knot[sel], cm.item[sel])


#: the name :attr:`Plan.lifts` gives the table
TABLE = "table"


def _reach(plan, p_ES: np.ndarray) -> np.ndarray:
    """m, per offset ``p_ES (..., 3)`` from the TCP: how far a point rigid with the hand may move within the
    plan's contact path tolerances (:attr:`Plan.path_tol`: the position's plus the rotation's sweep)."""
    tp, tr = getattr(plan, "path_tol", (0.0, 0.0))
    return float(tp) + float(tr) * np.linalg.norm(np.asarray(p_ES, float), axis=-1)


def held_table_floors(plan: Plan, clearance: float) -> tuple[np.ndarray | None, ...]:
    """Per knot, the lower bounds ``(P,)`` m of the held object's sphere heights over the table less their
    radii (None where nothing is held): ``clearance`` where it is transported clear of everything
    (:attr:`Plan.held_vs_table`); elsewhere no lower than the retargeted reference puts it, and no higher
    than ``clearance`` at a transport's end knots and 0 in contact: at a transport's first knot after a
    Grasp the tool lifted off the table by the demonstration may not sink back onto it, and at a Use or
    Release it goes no deeper than the demonstration's own contact with the table (less the path
    tolerances' reach, :func:`_reach`; the conservative spheres of a flat tool lying on the table are
    below its top there)."""
    out: list[np.ndarray | None] = []
    for k in range(plan.n):
        H = plan.held[k]
        if H.shape[0] == 0:
            out.append(None)
            continue
        if plan.held_vs_table[k]:
            out.append(np.full(H.shape[0], float(clearance)))
            continue
        X = plan.X_ref[k]
        z = X[2, :3] @ H[:, :3].T + X[2, 3] - H[:, 3]
        contact = not plan.hand_vs_table[k]
        cap = 0.0 if contact else float(clearance)
        slack = _reach(plan, H[:, :3]) if contact else 0.0
        out.append(np.minimum(cap, z - slack))
    return tuple(out)


def _tcp_offsets(sp) -> np.ndarray:
    """``(3, S)`` m, the arm spheres' centres in the TCP frame at the nominal configuration (exact for the
    spheres rigid with the TCP)."""
    p, R, P = (np.asarray(v, float) for v in sp.chain(sp.kin.q_nominal))
    return R.T @ (P - p.reshape(3, 1))


def _lifted(plan, lb: np.ndarray, knot: np.ndarray, item: np.ndarray, against: np.ndarray) -> np.ndarray:
    """``lb`` with the rows that :attr:`Plan.lifts` names (knot's frame, sphere, object) raised by their lift
    (a plan without lifts, or the sample configurations of :func:`interval_clearance`, keep ``lb``)."""
    lifts = getattr(plan, "lifts", None)
    if not lifts or lb.size == 0:
        return lb
    lb = lb.copy()
    frame = np.asarray(plan.frames)[knot]
    for (f, i, o), v in lifts.items():
        lb[(frame == f) & (item == i) & (against == o)] += float(v)
    return lb


class _NoHeld:
    """A plan view without held objects (the groups of arm spheres at contact knots; the held object's
    spheres there are a group of their own)."""

    def __init__(self, plan: Plan):
        self._plan = plan
        self.held = tuple(np.zeros((0, 4)) for _ in plan.held)


class ObjectClearance(Family):
    """Sphere-to-object distances ``>= clearance``, one row per sphere-object pair; a solver's ``active``
    mask restricts the pairs it receives (those far from any obstacle at the warm start are left out); the
    report evaluates every pair."""

    name, unit = "object_clearance", "m"
    report_tol = 1e-5
    row_mask = "rows"
    diagnosis_group = "object_clearance"
    prune = {"casadi": ("distance", OBJECT_MARGIN), "drake": ("distance", OBJECT_MARGIN)}
    formulation = {
        "casadi": "shared family rows (CasADi sphere model vs object cylinders), active set",
        "drake": ("NOT Drake's MinimumDistanceLowerBoundConstraint: the shared sphere-vs-object-cylinder rows "
                  "evaluated by CasADi, one Drake constraint per knot (the scene objects are not in the "
                  "optimisation plant)")}

    def __init__(self, plan: Plan, sp: SymbolicPanda, clearance: float):
        self.plan = plan
        self.clearance = float(clearance)
        self.hand = np.array([s.link in HAND_LINKS for s in sp.sphere_list])
        #: spheres rigid with the TCP: the hand, the fingers and the link-7 flange they sit on
        self.wrist = self.hand | np.array([s.link == "panda_link7" for s in sp.sphere_list])
        # in contact (Grasp / Use / Release, and a transport's end knots) the hand and the held object
        # follow the object-relative keyframes and path, close to what they act on: the arm links keep the
        # clearance there, the hand, the fingers and the held object must only stay out of the other objects
        # (lower bound 0)
        knots = np.array([k for k in range(plan.n) if plan.obstacles[k]], dtype=int)
        free = knots[plan.held_vs_table[knots] | (plan.hand_vs_table[knots] & np.array(
            [plan.held[k].shape[0] == 0 for k in knots], bool))]
        self._knots, self._free = knots, free
        #: knots holding an object: its spheres keep the clearance from the base column there
        self._held_knots = np.array([k for k in range(plan.n) if plan.held[k].shape[0]], dtype=int)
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

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:
        """Sphere-object distances less the spheres' radii; ``active`` (a mask over every pair) optionally
        restricts the rows computed (a solver's active set)."""
        plan = self.plan
        knots, free = self._knots, self._free
        if knots.size == 0 and self._held_knots.size == 0:
            return no_rows()
        contact = np.flatnonzero(self.contact)
        key = id(sp)
        if getattr(self, "_map_key", None) != key:
            held_only = np.zeros(sp.n_spheres, bool)
            # at contact knots the held object's spheres keep out of every obstacle (lower bound 0), as the
            # hand's do: the tool touches only what its segment acts on
            groups = [(g_, lb_) for g_, lb_ in (
                (_centre_map(sp, plan, free, None) if free.size else None, self.clearance),
                (_centre_map(sp, _NoHeld(plan), contact, ~self.hand) if contact.size else None, self.clearance),
                (_centre_map(sp, _NoHeld(plan), contact, self.hand) if contact.size else None, 0.0),
                (_centre_map(sp, plan, contact, held_only) if contact.size else None, 0.0),
                (_centre_map(sp, plan, self._held_knots, held_only) if self._held_knots.size else None,
                 self.clearance))
                if g_ is not None and g_.size]
            cm = CentreMap.concat([g_ for g_, _ in groups])
            lb_c = np.concatenate([np.full(g_.size, lb_) for g_, lb_ in groups])
            # pairs (centre m, obstacle j of its knot), centre-major; the last group's centres (the held
            # object's) pair with the base column only
            on_base = np.arange(cm.size) >= cm.size - (groups[-1][0].size if self._held_knots.size else 0)
            counts = np.where(on_base, 1, self._n_obs[cm.knot])
            cols = np.repeat(np.arange(cm.size), counts)
            jj = np.arange(cols.size) - np.repeat(np.cumsum(counts) - counts, counts)
            base = on_base[cols]
            jj = np.where(base, 0, jj)
            O = np.where(base[:, None], _BASE_ROW[None, :], self._obs[cm.knot[cols], jj])
            names = np.where(base, BASE_COLUMN.name, self._names[cm.knot[cols], jj]).astype(object)
            lb_p = self._target_floors(sp, cm, cols, O, names, lb_c[cols])
            self._pairs = (cm, _lifted(plan, lb_p, cm.knot[cols], cm.item[cols], names), cols, O, names)
            self._map_key = key
        cm, lb_p, cols, O_all, names_all = self._pairs
        kn, ids, r = cm.knot, cm.item, cm.radius
        sel = np.arange(cols.size) if active is None else np.flatnonzero(active)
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
        return Rows(d, lb_p[sel], np.full(m, INF), kn[cols_a], ids[cols_a], names)

    def _target_floors(self, sp, cm: CentreMap, cols: np.ndarray, O: np.ndarray, names: np.ndarray,
                       lb: np.ndarray) -> np.ndarray:
        """``lb`` (per pair) with the pairs of a Use's target (:attr:`Plan.use_target`) and a sphere rigid
        with the hand lowered to what the retargeted reference does there: the hand's and fingers' spheres
        to ``min(lb, gap)``, the held tool's to ``min(lb, gap - reach)`` (the path tolerances' reach,
        :func:`_reach`: the tool works in its target as deep as the demonstration's contact, within the
        path's own tolerance). A plan view without references or targets keeps ``lb``."""
        plan = self.plan
        targets = getattr(plan, "use_target", ())
        if not targets or not any(targets) or cols.size == 0:
            return lb
        S = sp.n_spheres
        kn, it = cm.knot[cols], cm.item[cols]
        tgt = np.array([t or "" for t in targets], dtype=object)[kn]
        rigid = (it >= S) | self.wrist[np.minimum(it, S - 1)]
        sel = np.flatnonzero((tgt != "") & (names == tgt) & rigid & self.contact[kn])
        if sel.size == 0:
            return lb
        arm = _tcp_offsets(sp)
        p_ES = np.array([plan.held[kn[j]][it[j] - S, :3] if it[j] >= S else arm[:, it[j]] for j in sel])
        X = plan.X_ref[kn[sel]]
        C = np.einsum("nij,nj->ni", X[:, :3, :3], p_ES) + X[:, :3, 3]
        gap = _prism_gap((np.sqrt, np.maximum, np.minimum), C[:, 0], C[:, 1], C[:, 2], O[sel].T, cm.radius[cols[sel]])
        slack = np.where(it[sel] >= S, _reach(plan, p_ES), 0.0)
        out = np.array(lb, float, copy=True)
        out[sel] = np.minimum(out[sel], gap - slack)
        return out

    def keyframe_fixed(self, rows: Rows) -> np.ndarray:
        """Which of ``rows`` (this family's) belong to spheres the contact keyframes fix: the hand's, the
        fingers', link 7's and the held object's at Grasp / Use / Release knots (the base column aside).
        No posture of the arm moves them; only another grasp (a symmetry turn of the object) can."""
        S = self.wrist.size
        it = np.asarray(rows.item, int)
        rigid = (it >= S) & (np.asarray(rows.other, dtype=object) != BASE_COLUMN.name) if rows.other is not None \
            else np.zeros(it.size, bool)
        return self.contact[rows.knot] & (rigid | ((it < S) & self.wrist[np.minimum(it, S - 1)]))


class WristGap(NamedTuple):
    """The object-clearance rows of the spheres rigid with the TCP at some knots, from the TCP poses alone
    (:func:`wrist_gaps`): per row the gap less its lower bound (m, negative: short of it), the knot, the
    sphere (index into :attr:`SymbolicPanda.sphere_list`), its distance from the TCP (m) and the object."""

    margin: np.ndarray
    knot: np.ndarray
    sphere: np.ndarray
    arm: np.ndarray
    other: np.ndarray


def wrist_gaps(plan: Plan, sp: SymbolicPanda, clearance: float, knots, X_WE: np.ndarray | None = None) -> WristGap:
    """The :class:`ObjectClearance` rows of the hand, finger and link-7 spheres (rigid with the TCP) at
    ``knots`` with the TCP at the poses ``X_WE`` (default: the plan's references there), with no joint
    configuration: the spheres' offsets in the TCP frame are the model's own (constant), the bounds and
    obstacles the family's (0 for the hand and fingers at contact knots, ``clearance`` otherwise)."""
    fam = ObjectClearance(plan, sp, clearance)
    knots = np.asarray(knots, int)
    X = plan.X_ref[knots] if X_WE is None else np.asarray(X_WE, float)
    sel = np.flatnonzero(fam.wrist)
    p_ES = _tcp_offsets(sp)[:, sel]  # (3, W) in the TCP frame
    arm = np.linalg.norm(p_ES, axis=0)
    targets = getattr(plan, "use_target", ()) or (None,) * plan.n
    out: list[tuple] = []
    for i, k in enumerate(knots):
        n_obs = int(fam._n_obs[k])
        if n_obs == 0:
            continue
        C = X[i, :3, :3] @ p_ES + X[i, :3, 3:4]  # (3, W)
        O = fam._obs[k, :n_obs]  # (J, 8)
        W = sel.size
        cx, cy, cz = (np.repeat(C[c], n_obs) for c in range(3))
        Ot = np.tile(O, (W, 1)).T
        r = np.repeat(sp.sphere_radii[sel], n_obs)
        d = _prism_gap((np.sqrt, np.maximum, np.minimum), cx, cy, cz, Ot, r)
        lb = np.where(fam.contact[k] & np.repeat(fam.hand[sel], n_obs), 0.0, fam.clearance)
        names = np.tile(fam._names[k, :n_obs], W)
        if targets[k] is not None and fam.contact[k]:  # the Use's target: the floor at the reference's gap
            on = names == targets[k]
            Cr = plan.X_ref[k, :3, :3] @ p_ES + plan.X_ref[k, :3, 3:4]
            ref = _prism_gap((np.sqrt, np.maximum, np.minimum), *(np.repeat(Cr[c], n_obs) for c in range(3)), Ot, r)
            lb = np.where(on, np.minimum(lb, ref), lb)
        out.append((d - lb, np.full(d.size, k), np.repeat(sel, n_obs), np.repeat(arm, n_obs), names))
    if not out:
        z = np.zeros(0)
        return WristGap(z, z.astype(int), z.astype(int), z, z.astype(object))
    return WristGap(*(np.concatenate(c) for c in zip(*out)))


@dataclass(frozen=True)
class _IntervalPlan:
    """The sample configurations between knots as knots of their own, for :func:`interval_clearance`:
    each sample carries its interval's obstacles and held object (those of the interval's first knot, in
    the same segment) and is checked as fully as both of its knots are."""

    obstacles: tuple
    held: tuple
    held_vs_table: np.ndarray
    hand_vs_table: np.ndarray
    #: per sample, the held object's table floors (:func:`held_table_floors`), the looser of its knots'
    held_floor: tuple

    @property
    def n(self) -> int:
        return len(self.obstacles)


def _interval_floors(plan: Plan, pos: np.ndarray, clearance: float) -> tuple:
    """Per knot interval starting at ``pos (M,)``: the held object's table floors of :func:`held_table_floors`,
    the smaller of the interval's two knots' (the first knot's where the two hold different objects)."""
    floors = held_table_floors(plan, clearance)
    out = []
    for k in np.asarray(pos, int):
        a, b = floors[k], floors[min(k + 1, plan.n - 1)]
        out.append(a if a is None or b is None or a.shape != b.shape else np.minimum(a, b))
    return tuple(out)


def interval_clearance(plan: Plan, sp: SymbolicPanda, Q: np.ndarray, clearance: float,
                       samples: tuple[float, ...] = (0.25, 0.5, 0.75), max_step: float | None = None) -> np.ndarray:
    """Clearance BETWEEN the knots: ``(N - 1,)`` m, per interval ``(k, k + 1)`` of a Transport the
    smallest sphere-to-object and sphere-to-table distance (less the row's lower bound, plus
    ``clearance``) at the configurations ``(1 - s) q_k + s q_(k+1)`` (``inf`` where the interval is not
    checked: another segment type, or the knots in different segments).

    :class:`ObjectClearance` and :class:`TableClearance` bound the distances at the knots only, and a
    Transport's knots can lie far apart in hand travel, so a path that clears an object at every knot can
    cut through it (or take the held object through the table) between two. The rows are the families'
    own, evaluated at the samples.

    ``max_step`` (m): an interval whose farthest-moving sphere (arm or held object) travels ``D`` between
    its knots is sampled evenly at ``max(len(samples), ceil(D / max_step) - 1)`` interior points instead,
    so that no sphere moves much more than ``max_step`` between two samples (the distance is 1-Lipschitz
    in a sphere's centre: the chord's minimum is then at most about ``max_step / 2`` below the samples')."""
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


def _sphere_travel(plan: Plan, sp: SymbolicPanda, Q: np.ndarray, ks: np.ndarray) -> np.ndarray:
    """m, per knot interval ``(k, k + 1)`` of ``ks``: the largest distance any arm sphere centre, or any
    sphere of the object held at ``k``, moves between the two knots (straight-line, end to end)."""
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


def sample_clearance(plan: Plan, sp: SymbolicPanda, Qv: np.ndarray, pos: np.ndarray, clearance: float) -> np.ndarray:
    """m, per configuration ``Qv (M, 7)`` lying in the knot interval that starts at knot ``pos (M,)``,
    its smallest distance to the table, the objects of that interval and its own far-apart links
    (:class:`~tbbf_planner.transfer.self_clearance.SelfClearance`; and its held object's), as a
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
                          plan.hand_vs_table[pos] & plan.hand_vs_table[nxt], _interval_floors(plan, pos, clearance))
    from tbbf_planner.transfer.self_clearance import SelfClearance  # (it builds on this module)

    fams = [TableClearance(vplan, sp, clearance), SelfClearance(vplan, sp, clearance)]
    if any(vplan.obstacles) or any(h.shape[0] for h in vplan.held):
        fams.append(ObjectClearance(vplan, sp, clearance))
    cache = NumericCache()
    for fam in fams:
        g, rows = evaluate_numeric(fam, Qv, sp, cache)
        if rows.knot.size == 0:
            continue
        np.minimum.at(out, rows.knot, np.asarray(g, float).ravel() - rows.lb + clearance)
    return out


def chord_shortfalls(plan: Plan, sp: SymbolicPanda, Q: np.ndarray, k: int, clearance: float, target: float
                     ) -> dict[tuple[int, str], float]:
    """m, per ``(sphere, against)`` (an object's name, :data:`TABLE`, or ``"self"`` for the arm's own links)
    whose rows come below ``target`` on the joint-space chord of the knot interval ``(k, k + 1)``: by how
    much at most (``target`` less the distance counted as :func:`sample_clearance` counts it). The chord is
    sampled as :func:`interval_clearance` samples it with ``max_step = clearance``."""
    Q = np.asarray(Q, dtype=float)
    ks = np.array([k], int)
    m = max(3, int(np.ceil(_sphere_travel(plan, sp, Q, ks)[0] / clearance)) - 1)
    s = np.arange(1, m + 1) / (m + 1.0)
    Qv = (1.0 - s)[:, None] * Q[k] + s[:, None] * Q[k + 1]
    pos = np.full(m, k)
    vplan = _IntervalPlan(tuple(plan.obstacles[k] for _ in pos), tuple(plan.held[k] for _ in pos),
                          np.full(m, bool(plan.held_vs_table[k] and plan.held_vs_table[k + 1])),
                          np.full(m, bool(plan.hand_vs_table[k] and plan.hand_vs_table[k + 1])),
                          _interval_floors(plan, pos, clearance))
    from tbbf_planner.transfer.self_clearance import SelfClearance  # (it builds on this module)

    fams = [TableClearance(vplan, sp, clearance), SelfClearance(vplan, sp, clearance)]
    if plan.obstacles[k] or plan.held[k].shape[0]:
        fams.append(ObjectClearance(vplan, sp, clearance))
    cache = NumericCache()
    out: dict[tuple[int, str], float] = {}
    for fam in fams:
        g, rows = evaluate_numeric(fam, Qv, sp, cache)
        if rows.knot.size == 0:
            continue
        short = target - (np.asarray(g, float).ravel() - rows.lb + clearance)
        for j in np.flatnonzero(short > 0.0):
            against = (TABLE if fam.name == "table_clearance" else "self" if fam.name == "self_clearance"
                       else str(rows.other[j]))
            key = (int(rows.item[j]), against)
            out[key] = max(out.get(key, 0.0), float(short[j]))
    return out
