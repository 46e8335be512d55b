"""The arm's self-clearance family: collision spheres of links far apart in the chain, and the held
object, kept apart at the knots.

The simulation filters the arm's self-collisions (the URDF's capsules of neighbouring links overlap by
design), so a plan that folds the hand into the elbow would otherwise pass every check. This family
checks the pairs that CAN meet:

* arm spheres of links at least :data:`MIN_JOINT_GAP` joints apart (link 3 against link 6, link 7, the
  hand and the fingers; link 4 against link 7, the hand and the fingers). Closer pairs are left out: the
  URDF's generous capsules of links two joints apart overlap in ordinary postures (measured on every
  task's seed-0 demonstration: link 5 against link 7 down to -10.4 mm, link 3 against link 5 down to
  -9.2 mm), so they do not describe a collision of the real arm; the pairs kept are at least 78 mm apart
  at the nominal posture and over every demonstration (:func:`self_pairs`);
* the held object's spheres (:attr:`~tbbf_planner.transfer.retarget.Plan.held`) against the spheres of
  links 3 and 4 (a long tool swung into the elbow).

Links 0-2 carry no collision spheres in the planner's model (they stay at the base, out of the
workspace the layouts use). Each row is a centre distance less both radii, ``>= clearance`` (m); a
solver receives only the pairs within :data:`SELF_MARGIN` of the clearance at its warm start (the active
set adds any that come closer). A distance between two moving centres couples two spheres (or a sphere
and the hand's pose, for the held object): the lifted Hessian assembles those pairs' terms per knot beside
its per-sphere blocks (:func:`~tbbf_planner.transfer.backends._pair_pattern`), so a solve with active
rows of this family stays lifted.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from tbbf_planner.transfer.clearance import CentreMap, _centre_map
from tbbf_planner.transfer.family import INF, Family, Rows, no_rows
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import Plan

__all__ = ["SelfClearance", "self_pairs", "MIN_JOINT_GAP", "SELF_MARGIN", "HELD_VS_JOINTS"]

#: arm spheres whose links are this many joints apart or more are checked against each other
MIN_JOINT_GAP = 3
#: the held object is checked against the spheres of the links of these joints
HELD_VS_JOINTS = (3, 4)
#: m beyond the clearance: the pairs a solver receives are those this close at its warm start
SELF_MARGIN = 0.06


def self_pairs(sp: SymbolicPanda) -> np.ndarray:
    """``(P, 2)`` arm sphere index pairs ``a < b`` checked against each other (module docstring)."""
    return _pairs(tuple(int(s.joint) for s in sp.sphere_list))


@lru_cache(maxsize=4)
def _pairs(joints: tuple[int, ...]) -> np.ndarray:
    j = np.asarray(joints)
    a, b = np.triu_indices(j.size, 1)
    keep = np.abs(j[b] - j[a]) >= MIN_JOINT_GAP
    return np.stack([a[keep], b[keep]], axis=1)


def _take(cm: CentreMap, idx: np.ndarray) -> CentreMap:
    return CentreMap(*(getattr(cm, f)[idx] for f in ("radius", "knot", "item", "index", "coef")))


class SelfClearance(Family):
    """Distances between the collision spheres of far-apart links (and the held object and the elbow)
    less their radii ``>= clearance``, one row per pair and knot."""

    name, unit = "self_clearance", "m"
    report_tol = 1e-5
    row_mask = "rows"
    diagnosis_group = "self_clearance"
    prune = {"casadi": ("distance", SELF_MARGIN), "drake": ("distance", SELF_MARGIN)}
    formulation = {
        "casadi": "shared family rows (CasADi sphere model, sphere pairs of far-apart links), active set",
        "drake": ("NOT Drake's self-collision query: the shared sphere-pair rows evaluated by CasADi, one Drake "
                  "constraint per knot")}

    def __init__(self, plan: Plan, sp: SymbolicPanda, clearance: float):
        self.plan = plan
        self.clearance = float(clearance)
        self._key = None

    def _maps(self, sp: SymbolicPanda) -> tuple[CentreMap, CentreMap]:
        """The two centres of every row, in row order (knot-major; per knot the arm pairs, then the held
        object's spheres against the elbow's)."""
        plan, S = self.plan, sp.n_spheres
        knots = np.arange(plan.n)
        full = _centre_map(sp, plan, knots, None)  # arm: knot-major k * S + s; then the held spheres
        pairs = self_pairs(sp)
        elbow = np.flatnonzero(np.isin([s.joint for s in sp.sphere_list], HELD_VS_JOINTS))
        held_at = np.flatnonzero(full.item >= S)
        ia, ib = [], []
        for k in knots:
            ia.append(k * S + pairs[:, 0])
            ib.append(k * S + pairs[:, 1])
            hk = held_at[full.knot[held_at] == k]
            if hk.size and elbow.size:
                ia.append(np.repeat(hk, elbow.size))
                ib.append(np.tile(k * S + elbow, hk.size))
        ia_, ib_ = np.concatenate(ia).astype(int), np.concatenate(ib).astype(int)
        A, B = _take(full, ia_), _take(full, ib_)
        links = [s.link for s in sp.sphere_list]  # B is always an arm sphere (the held ones are A)
        self._other = np.array([links[i] for i in B.item], dtype=object)
        return A, B

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:
        """Pair distances less both radii; ``active`` (a mask over every row) restricts the rows computed."""
        if self._key != id(sp):
            self._A, self._B = self._maps(sp)
            self._key = id(sp)
        A, B = self._A, self._B
        if A.size == 0:
            return no_rows()
        sel = np.arange(A.size) if active is None else np.flatnonzero(active)
        view = sp.view(Q)
        r = A.radius[sel] + B.radius[sel]
        if isinstance(view.chain(), ca.DM):
            D = A.centres(view)[:, sel] - B.centres(view)[:, sel]
            g = np.sqrt((D * D).sum(axis=0)) - r
        else:
            D = A.centres(view, sel) - B.centres(view, sel)
            g = (ca.sqrt(ca.sum1(D * D) + 1e-12) - ca.DM(r).T).T
        m = sel.size
        return Rows(g, np.full(m, self.clearance), np.full(m, INF), A.knot[sel], A.item[sel], self._other[sel])
