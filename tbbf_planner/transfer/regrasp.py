"""The grasps retried where a solve failed: the other grasps of the objects held where the failed solve
left its constraints violated (:func:`culprits`, :func:`regrasp_plans`).

The grasp search before the first solve (:mod:`~tbbf_planner.transfer.grasp_search`) looks at what no
solver can change: the hand, the fingers and link 7 follow the object-relative keyframes. What it cannot
see is the rest of the arm: with the hand fixed at a grasp, the forearm and link 6 keep only the arm's
one-dimensional self-motion, and a tall object beside the grasped one (a bottle, a cereal box) can leave
no posture of that motion clear. The failed solve says where: its violated segments, and through them the
object whose grasp placed the hand there. That object's other grasps — its discrete symmetry turns (a
box taken from its other side) and its grasps turned about the fingers' closing axis — are the retries,
those whose hand clears the other objects at the contact knots they fix (checked from the TCP poses alone,
no inverse kinematics) ranked by their warm start (:func:`~tbbf_planner.transfer.warm_start.warm_start_score`).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.budget import Budget, candidate_work
from tbbf_planner.transfer.clearance import wrist_gaps
from tbbf_planner.transfer.grasp_checks import HAND_BLOCK_TOL
from tbbf_planner.transfer.grasp_search import GRASP_ROLLS, _hand_table_shortfall, _holder_at, _own_knots, same_turn
from tbbf_planner.transfer.retarget import Plan, build_plan
from tbbf_planner.transfer.symmetry import yaw_symmetry
from tbbf_planner.transfer.warm_start import object_clearance_rows, warm_start_score

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.kinematics import SymbolicPanda
    from tbbf_planner.transfer.problem import TransferProblem
    from tbbf_planner.transfer.report import ConstraintReport

__all__ = ["ARM_BLOCK_TOL", "REGRASP_ROLLS", "REGRASP_SOLVES", "arm_blocked", "culprits", "grasp_key", "grasp_rank",
           "hand_blocked", "own_arm_shortfall", "regrasp_plans"]

log = logging.getLogger(__name__)

#: rad, the turns about the fingers' closing axis a held object's grasp is retried at
#: (:func:`regrasp_plans`), with its demonstrated grasp (0): a parallel-jaw grasp holds the object between
#: the same two faces whatever this turn, and beyond about 0.45 rad the wrist tilts over the object's edge
REGRASP_ROLLS = (0.0, *GRASP_ROLLS[:6])

#: the most retry solves :func:`~tbbf_planner.transfer.solve._attempts` gives the grasps of
#: :func:`regrasp_plans` after a failed solve (each only while the budget lasts)
REGRASP_SOLVES = 3


def grasp_key(plan: Plan) -> tuple:
    """A hashable key of ``plan``'s grasps: its symmetry turns and grasp rolls (rad, rounded to 1 mrad;
    a turn by ``2π`` is the same grasp)."""
    def norm(d, wrap):
        out = []
        for k, v in sorted(d.items()):
            a = float((v + math.pi) % (2 * math.pi) - math.pi) if wrap else float(v)
            if abs(abs(a) - math.pi) < 1e-6:
                a = math.pi
            if abs(a) > 5e-4:
                out.append((k, round(a, 3)))
        return tuple(out)

    return norm(plan.symmetry_turn, True), norm(plan.grasp_roll, False)


def _grasped(problem: TransferProblem) -> list[str]:
    out: list[str] = []
    for s in problem.segments:
        if s.therblig is Therblig.GRASP and s.obj in problem.X_WO_new and s.obj not in out:
            out.append(s.obj)
    return out


def culprits(problem: TransferProblem, plan: Plan, report: ConstraintReport) -> list[str]:
    """The grasped objects whose grasps placed the hand where ``report`` (of a solve of ``plan``) is
    violated, in the order of the first violated segment of each: at each violated entry's worst knot,
    the object held there (:func:`~tbbf_planner.transfer.grasp_search._holder_at`), else (a reach with an
    empty hand) the object of the next Grasp, whose grasp the reach ends at."""
    grasped = set(_grasped(problem))
    segs = plan.knot_segments
    out: list[str] = []
    for e in sorted((e for e in report.entries if not e.satisfied), key=lambda e: (e.segment, e.knot)):
        held = _holder_at(problem, plan, int(e.knot))
        if held is None:
            nxt = (s.obj for s in segs[int(e.segment):] if s.therblig is Therblig.GRASP and s.obj in grasped)
            held = next(nxt, None)
        if held is not None and held in grasped and held not in out:
            out.append(held)
    return out


def _variants(problem: TransferProblem, plan: Plan, name: str) -> list[tuple[dict, dict]]:
    """``(turns, rolls)`` of ``plan`` with ``name``'s grasp changed: each of its discrete symmetry turns
    (continuous ones keep their heading) at each roll of :data:`REGRASP_ROLLS`, ``plan``'s own left out."""
    spec = next((o.spec for o in problem.scene.objects if o.name == name), None)
    sigma = yaw_symmetry(spec) if spec is not None else 2 * math.pi
    t0 = float(plan.symmetry_turn.get(name, 0.0))
    m = int(round(2 * math.pi / sigma)) if 0.0 < sigma < 2 * math.pi - 1e-9 else 1
    turns = [float((t0 + j * sigma + math.pi) % (2 * math.pi) - math.pi) if j else t0 for j in range(m)]
    r0 = float(plan.grasp_roll.get(name, 0.0))
    out = []
    for t in turns:
        for r in REGRASP_ROLLS:
            if same_turn(t, t0) and abs(r - r0) < 1e-6:
                continue
            rolls = {k: v for k, v in dict(plan.grasp_roll, **{name: r}).items() if v != 0.0}
            out.append((dict(plan.symmetry_turn, **{name: t}), rolls))
    return out


def hand_blocked(problem: TransferProblem, sp: SymbolicPanda, plan: Plan, name: str) -> bool:
    """Whether the hand (hand, fingers, link 7: rigid with the TCP) comes short of its clearance by more
    than :data:`HAND_BLOCK_TOL` at the contact knots ``name``'s grasp places it at
    (:func:`~tbbf_planner.transfer.grasp_search._own_knots`), from the TCP poses alone."""
    knots = np.flatnonzero(_own_knots(problem, plan, name))
    if knots.size == 0:
        return False
    gaps = wrist_gaps(plan, sp, problem.limits.clearance, knots)
    return bool(gaps.margin.size and gaps.margin.min() < -HAND_BLOCK_TOL)


#: m: an arm sphere (not rigid with the TCP: link 6, the forearm) at the contact knots of a grasp whose warm
#: start comes short of its clearance by more than this marks the grasp as one to look past before the first
#: solve (:func:`arm_blocked`); the solver moves such spheres only along the arm's self-motion
ARM_BLOCK_TOL = 5e-3


def own_arm_shortfall(problem: TransferProblem, sp: SymbolicPanda, plan: Plan, Q: np.ndarray, ok: np.ndarray,
                      name: str) -> float:
    """m, the largest clearance shortfall at the warm start ``Q`` (``ok`` per knot) of the arm spheres
    NOT rigid with the TCP at the reached contact knots ``name``'s grasp places the hand at
    (:func:`~tbbf_planner.transfer.grasp_search._own_knots`)."""
    fam, g, rows = object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return 0.0
    at = (_own_knots(problem, plan, name) & np.asarray(ok, bool))[rows.knot]
    sel = at & ~fam.keyframe_fixed(rows)
    return float(np.maximum(rows.lb[sel] - g[sel], 0.0).max(initial=0.0))


def grasp_rank(problem: TransferProblem, sp: SymbolicPanda, plan: Plan, Q: np.ndarray, ok: np.ndarray,
               score: float, name: str) -> tuple[bool, bool, float]:
    """How :func:`regrasp_plans` ranks a plan for ``name``'s grasp (lower is better): whether its warm start
    leaves a pose-constrained knot (keyframe, contact path) unreached anywhere (a grasp turned here can
    lose another's keyframe: the turn ramps over the neighbouring transports), whether the hand is blocked
    (:func:`hand_blocked`) or an arm sphere more than :data:`ARM_BLOCK_TOL` short of its clearance
    (:func:`own_arm_shortfall`) at the contact knots of ``name``'s grasp, then the warm-start score."""
    fixed = np.ones(plan.n, bool)
    fixed[np.asarray(plan.free, int)] = False
    lost = bool((fixed & ~np.asarray(ok, bool)).any())
    blocked = hand_blocked(problem, sp, plan, name) or own_arm_shortfall(problem, sp, plan, Q, ok, name) > ARM_BLOCK_TOL
    return lost, blocked, float(score)


def arm_blocked(problem: TransferProblem, sp: SymbolicPanda, plan: Plan, Q: np.ndarray, ok: np.ndarray) -> list[str]:
    """The grasped objects (in the order of use) at whose grasps the warm start ``Q`` leaves an arm sphere
    more than :data:`ARM_BLOCK_TOL` short of its clearance at the contact knots (:func:`own_arm_shortfall`),
    or the hand blocked there (:func:`hand_blocked`)."""
    return [n for n in _grasped(problem)
            if hand_blocked(problem, sp, plan, n) or own_arm_shortfall(problem, sp, plan, Q, ok, n) > ARM_BLOCK_TOL]


def regrasp_plans(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, plan: Plan,
                  names: list[str], tried: set, budget: Budget | None = None
                  ) -> list[tuple[tuple, Plan, np.ndarray, np.ndarray]]:
    """The plans with the other grasps of the objects ``names`` (:func:`culprits`; one object's grasp
    changed at a time, the others as in ``plan``), best first, each ``(rank, plan, Q0, ok)``: every
    symmetry turn and roll (:data:`REGRASP_ROLLS`) whose hand clears the other objects at the contact knots
    that grasp fixes (:func:`hand_blocked`; no solver moves it there) and, at its warm start, the table
    there; ranked by :func:`grasp_rank`. Grasps whose :func:`grasp_key` is in ``tried`` are left out. With
    ``budget``, no further candidate is scored once it is spent."""
    lim, margin = problem.panda_limits(), problem.limits.joint_margin
    scored = []
    for name in names:
        for turns, rolls in _variants(problem, plan, name):
            p = build_plan(problem, turns, rolls=rolls)
            if grasp_key(p) in tried or hand_blocked(problem, sp, p, name):
                continue
            if budget is not None and not budget.take("candidate", candidate_work(p.n)):
                break
            sc, Q, ok, _ = warm_start_score(p, kin, lim, margin, problem, sp)
            if _hand_table_shortfall(problem, p, sp, Q) > HAND_BLOCK_TOL:
                continue
            scored.append((grasp_rank(problem, sp, p, Q, ok, sc, name), len(scored), p, Q, ok))
    scored.sort(key=lambda x: x[:2])
    if scored:
        log.info("regrasp: %d grasps of %s clear the hand; best %s turned %s (rank %s)", len(scored), names,
                 {k: round(v, 3) for k, v in scored[0][2].symmetry_turn.items()},
                 {k: round(v, 3) for k, v in scored[0][2].grasp_roll.items()}, scored[0][0])
    return [(r, p, Q, ok) for r, _, p, Q, ok in scored]
