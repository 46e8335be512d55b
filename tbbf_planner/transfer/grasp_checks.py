"""The per-object checks of the grasp search (:mod:`~tbbf_planner.transfer.grasp_search`): whether
inverse kinematics follows an object's contact runs under a grasp and how close the hand there comes to
the other objects (:func:`turn_check`), the looser per-knot check of a grasp it calls untrackable
(:func:`keyframe_check`), and the search for a roll between two rolls of a grid (:func:`_roll_between`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np

from tbbf_planner.transfer.budget import Budget, check_work
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.warm_start import contact_chains, object_clearance_rows, reach_knots, track_segment

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["HAND_BLOCK_TOL", "ROLL_BISECTIONS", "TurnCheck", "keyframe_check", "turn_check"]

#: m: a clearance shortfall of the hand (or link 7) larger than this at a Grasp / Use / Release knot
#: marks a symmetry turn as blocked (:func:`turn_check`)
HAND_BLOCK_TOL = 1e-3


class TurnCheck(NamedTuple):
    """An object's symmetry turn checked by :func:`turn_check`: IK follows its contact runs
    (``trackable``); the smallest clearance margin there (m, negative: short of the clearance) of the
    spheres the keyframes fix, the object it is against and the knot where it is (-1: none)."""

    trackable: bool
    hand_margin: float
    against: str | None = None
    knot: int = -1


def turn_check(problem: TransferProblem, kin: PandaKinematics, name: str, turn: float,
               sp: SymbolicPanda | None = None, rolls: dict[str, float] | None = None) -> TurnCheck:
    """:class:`TurnCheck` of object ``name`` taken at symmetry turn ``turn`` (rad) (and the grasps turned
    about the fingers' axis by ``rolls``, object -> rad: :func:`~tbbf_planner.transfer.retarget.rolled_grasps`).

    Trackable: inverse kinematics follows every Grasp / Use / Release run acting on it
    (:func:`contact_chains`) continuously, inside the problem's joint margins and at joint speeds within
    the limits (:func:`track_segment`). With ``sp``, the hand margin is the smallest object-clearance
    margin along those runs of the spheres rigid with the TCP — hand, fingers (bound: out of the
    object) and link 7 (bound: the clearance), :meth:`ObjectClearance.keyframe_fixed` — ``inf``
    without obstacles, ``-inf`` when not trackable. The keyframes fix them relative to the object, so a
    hand in a can beside the block at the grasp is a collision no solver can remove; only a turn of the
    grasp can."""
    plan = build_plan(problem, {name: turn}, rolls=rolls)
    dq_max = np.asarray(problem.panda_limits().dq_max) * problem.limits.velocity_scale
    Q = np.array(plan.q_demo, float)
    chains = contact_chains(plan, name)
    for ch in chains:
        paths = track_segment(plan, kin, ch, margin=problem.limits.joint_margin, dq_max=dq_max)
        if not paths:
            return TurnCheck(False, -math.inf)
        Q[ch.start:ch.stop] = paths[0]
    if sp is None or not chains:
        return TurnCheck(True, math.inf)
    in_chain = np.zeros(plan.n, bool)
    for ch in chains:
        in_chain[ch.start:ch.stop] = True
    return _hand_margin(problem, plan, sp, Q, in_chain, True)


def _hand_margin(problem: TransferProblem, plan, sp: SymbolicPanda, Q: np.ndarray, knots: np.ndarray,
                 trackable: bool) -> TurnCheck:
    """The :class:`TurnCheck` (``trackable`` as given) with the worst margin (m) of the obstacle rows the
    keyframes fix at the knots where ``knots`` is True (``inf`` without such rows), the object it is
    against and its knot."""
    fam, g, rows = object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return TurnCheck(trackable, math.inf)
    sel = np.flatnonzero(knots[rows.knot] & fam.keyframe_fixed(rows))
    if sel.size == 0:
        return TurnCheck(trackable, math.inf)
    m = g[sel] - rows.lb[sel]
    j = int(np.argmin(m))
    return TurnCheck(trackable, float(m[j]), str(rows.other[sel[j]]), int(rows.knot[sel[j]]))


def keyframe_check(problem: TransferProblem, kin: PandaKinematics, name: str, turn: float, sp: SymbolicPanda,
                   rolls: dict[str, float] | None = None) -> TurnCheck | None:
    """The looser check of object ``name`` at symmetry turn ``turn`` (and the grasps turned by ``rolls``)
    for a grasp :func:`turn_check` calls untrackable: inverse kinematics of each knot of its Grasp / Use /
    Release runs on its own (:func:`~tbbf_planner.transfer.warm_start.reach_knots`), no continuity asked.
    None where a keyframe of those runs is out of reach inside the joint margins; else a
    :class:`TurnCheck` with ``trackable`` False and the hand margin (m) of the spheres the keyframes fix
    at the knots reached (:meth:`ObjectClearance.keyframe_fixed`; ``inf`` without obstacles), the object
    it is against and its knot. Those spheres follow the keyframes, so the margin is what any solve
    meets; whether the arm can join the postures is the whole plan's solve to judge."""
    plan = build_plan(problem, {name: turn}, rolls=rolls)
    Q = np.array(plan.q_demo, float)
    reached = np.zeros(plan.n, bool)
    key = np.zeros(plan.n, bool)
    key[np.asarray(plan.keyframes, int)] = True
    chains = contact_chains(plan, name)
    for ch in chains:
        Qc, okc = reach_knots(plan, kin, ch, margin=problem.limits.joint_margin)
        if not okc[key[ch.start:ch.stop]].all():
            return None
        Q[ch.start:ch.stop], reached[ch.start:ch.stop] = Qc, okc
    return _hand_margin(problem, plan, sp, Q, reached, False)


def _clear(c: TurnCheck) -> bool:
    return c.trackable and c.hand_margin >= -HAND_BLOCK_TOL


def _margin(c: TurnCheck) -> float:
    """The hand margin of a :class:`TurnCheck` (m), ``-inf`` where its contact runs are lost."""
    return c.hand_margin if c.trackable else -math.inf


#: the most rolls :func:`~tbbf_planner.transfer.grasp_search.free_grasps` checks between two neighbouring
#: rolls of its grid (per pair): a bisection of the 0.15-rad step down to about 5 mrad
ROLL_BISECTIONS = 5


def _roll_between(own: Callable[[float], float], others: Callable[[float], float], grid: dict[float, float],
                  budget: Budget | None) -> tuple[float | None, bool]:
    """A roll between two neighbouring rolls of the grid where the hand clears both the blocked object's
    contact runs (``own``: roll -> hand margin, m; ``grid``: its values at the grid's rolls) and those of
    the other objects the same grasp places it on (``others``: their smallest margin). Searched where the
    margins trade places between the neighbours (``own - others`` changes sign) and each neighbour clears
    one of the two, or the margins interpolated linearly clear both where they cross: a bisection on the
    sign of ``own - others``, which narrows onto the roll where the worse of the two is best when each
    changes monotonically, at most :data:`ROLL_BISECTIONS` rolls per pair. Returns ``(roll, complete)``:
    the roll (None where none was found) and whether the budget let every pair be searched."""
    rs = sorted(grid)
    for lo, hi in zip(rs, rs[1:]):
        a1, a2 = grid[lo], grid[hi]
        if not (math.isfinite(a1) and math.isfinite(a2)) or max(a1, a2) < -HAND_BLOCK_TOL:
            continue
        if budget is not None and not budget.take("check", check_work()):
            return None, False
        b1, b2 = others(lo), others(hi)
        if not (math.isfinite(b1) and math.isfinite(b2)):
            continue
        d1, d2 = a1 - b1, a2 - b2
        if d1 * d2 >= 0.0:
            continue
        each = min(max(a1, b1), max(a2, b2)) >= -HAND_BLOCK_TOL
        if not each and a1 + d1 / (d1 - d2) * (a2 - a1) < -HAND_BLOCK_TOL:
            continue
        for _ in range(ROLL_BISECTIONS):
            if budget is not None and not budget.take("check", check_work()):
                return None, False
            mid = 0.5 * (lo + hi)
            am = own(mid)
            bm = others(mid) if math.isfinite(am) else -math.inf
            if min(am, bm) >= -HAND_BLOCK_TOL:
                return mid, True
            if not (math.isfinite(am) and math.isfinite(bm)):
                break
            if (am - bm) * d1 > 0.0:
                lo, d1 = mid, am - bm
            else:
                hi = mid
    return None, True
