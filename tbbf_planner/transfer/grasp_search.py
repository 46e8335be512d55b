"""The grasp search: which symmetric equivalent of each object's new pose (a box taken from its other
side) and which turn of a grasp about the fingers' axis the transfer solves with, judged by the warm
start (:func:`~tbbf_planner.transfer.warm_start.warm_start_score`) and by whether the hand at the contact
keyframes clears the other objects (:func:`turn_check`); and the objects a layout blocks whichever way
round (:func:`blocked_objects`)."""

from __future__ import annotations

import itertools
import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.budget import Budget, candidate_work, check_work
from tbbf_planner.transfer.clearance import TableClearance
from tbbf_planner.transfer.family import evaluate_numeric
from tbbf_planner.transfer.grasp_checks import (HAND_BLOCK_TOL, ROLL_BISECTIONS, TurnCheck, _clear, _margin,
                                               _roll_between, keyframe_check, turn_check)
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import CONTACT, Plan, build_plan
from tbbf_planner.transfer.symmetry import symmetric_turns, yaw_of, yaw_symmetry
from tbbf_planner.transfer.warm_start import contact_chains, object_clearance_rows, warm_start_score

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["GRASP_ROLLS", "HAND_BLOCK_TOL", "ROLL_BISECTIONS", "TurnCheck", "alternative_plans", "blocked_objects",
           "choose_symmetry", "free_grasps", "keyframe_check", "object_turn_checks", "reachable_turns", "roll_grasps",
           "same_turn", "turn_check"]

log = logging.getLogger(__name__)

#: A plan and its warm start: ``(plan, Q0 (N, 7), ok (N,))``
PlanStart = tuple[Plan, np.ndarray, np.ndarray]


def same_turn(a: float, b: float) -> bool:
    """Whether two turns about z (rad) are the same rotation (``pi`` and ``-pi`` are)."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi) < 1e-9


def _contact_objects(problem: TransferProblem) -> list[str]:
    """The objects a Grasp / Use / Release acts on (with a new pose), in the order they are first used."""
    out: list[str] = []
    for s in problem.segments:
        if s.obj is not None and s.obj not in out and s.therblig in CONTACT and s.obj in problem.X_WO_new:
            out.append(s.obj)
    return out


def object_turn_checks(problem: TransferProblem, kin: PandaKinematics, name: str, sp: SymbolicPanda | None = None,
                       memo: dict | None = None, rolls: dict[str, float] | None = None
                       ) -> list[tuple[float, TurnCheck]]:
    """Every symmetry turn of object ``name`` worth trying
    (:func:`tbbf_planner.transfer.symmetry.symmetric_turns`, preferred first), each with its
    :func:`turn_check`. ``memo`` (a dict kept by the caller, per problem and ``sp``) saves repeating them."""
    if memo is not None and name in memo:
        return memo[name]
    spec = next((o.spec for o in problem.scene.objects if o.name == name), None)
    out = [(float(a), turn_check(problem, kin, name, a, sp, rolls))
           for a in symmetric_turns(spec, problem.X_WO_new[name], problem.X_WO_demo[name])]
    if memo is not None:
        memo[name] = out
    return out


def _preferred_turns(checks: list[tuple[float, TurnCheck]]) -> tuple[list[float], bool]:
    """The turns to choose among: those whose hand keeps its clearance (and whether it is those), else
    the merely reachable ones."""
    clear = [a for a, c in checks if c.trackable and c.hand_margin >= -HAND_BLOCK_TOL]
    return (clear, True) if clear else ([a for a, c in checks if c.trackable], False)


def reachable_turns(problem: TransferProblem, kin: PandaKinematics) -> dict[str, list[float]]:
    """Per object acted on by a Grasp / Use / Release, its symmetry turns
    (:func:`tbbf_planner.transfer.symmetry.symmetric_turns`, preferred first) under which inverse kinematics
    follows every keyframe and path pose fixed relative to it continuously, inside the problem's joint
    margins and at joint speeds within the limits (:func:`turn_check`). An object mapped to ``[]`` cannot
    be acted on as demonstrated at its new pose whatever grasp its symmetry allows: the layout is
    unreachable."""
    return {name: [a for a, c in object_turn_checks(problem, kin, name) if c.trackable]
            for name in _contact_objects(problem)}


def blocked_objects(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, memo: dict | None = None,
                    rolls: dict[str, float] | None = None) -> list[dict]:
    """The objects a Grasp / Use / Release acts on that the layout's other objects block as demonstrated:
    under every symmetry turn IK either loses their contact runs or the hand there comes into another
    object or short of its clearance (:func:`turn_check`), and at least one turn is of the second kind.
    Each entry: ``object``, the best turn's ``hand_margin_m`` (negative) and ``against``, and ``turns``
    (``turn_rad``, ``trackable``, ``hand_margin_m`` (``None`` where not trackable), ``against``)."""
    out = []
    for name in _contact_objects(problem):
        checks = object_turn_checks(problem, kin, name, sp, memo, rolls)
        tracked = [c for _, c in checks if c.trackable]
        if not tracked or any(c.hand_margin >= -HAND_BLOCK_TOL for c in tracked):
            continue
        best = max(tracked, key=lambda c: c.hand_margin)
        out.append({"object": name, "hand_margin_m": best.hand_margin, "against": best.against,
                    "turns": [{"turn_rad": a, "trackable": c.trackable,
                               "hand_margin_m": c.hand_margin if c.trackable else None,
                               "against": c.against} for a, c in checks]})
    return out


def choose_symmetry(problem: TransferProblem, kin: PandaKinematics, plan: Plan | None = None,
                    sp: SymbolicPanda | None = None, budget: Budget | None = None,
                    restrict: dict[str, list[float]] | None = None) -> PlanStart:
    """The plan whose symmetric object frames give the best-looking warm start.

    Retargeting first takes, per object, the symmetric equivalent of its new pose nearest the
    demonstrated heading (:func:`tbbf_planner.transfer.symmetry.symmetric_frame`). When that warm start
    shows unreachable knots or postures inside the joint margins, or (with ``sp``) a hand inside another
    object at a contact knot, each object's symmetric equivalents are checked (:func:`turn_check`): those
    under which every keyframe and path pose of the object is reachable and the hand clears the other
    objects there are preferred, then those merely reachable — a flip turned the other way round, a box
    grasped from its other side, away from the cereal box beside it. Then the other symmetric
    equivalents of the objects the segments act on are tried, one object at a time in the order they are
    used, discrete symmetries first (a box: its half turn; a cylinder: a grid of headings, and the
    headings of the other objects' frames, so that a held tool meets its target as turned as it was
    grasped). Where the hand is still blocked, other grasps (:func:`_unblock`). With ``budget``, no further
    candidate is scored once it is spent (the best so far is kept). ``restrict`` (object -> turns, rad,
    :func:`~.target_screen.restricted_turns`) keeps objects to those turns. Returns ``(plan, Q0, ok)``.

    Long: one search in stages (the per-object checks, then each object's equivalents); split, the
    candidates' bookkeeping would be passed between the parts."""
    lim, margin, restrict = problem.panda_limits(), problem.limits.joint_margin, restrict or {}
    plan = _restricted(problem, plan if plan is not None else build_plan(problem), restrict)
    best, Q0, ok, blocked = warm_start_score(plan, kin, lim, margin, problem, sp)
    if best < 10.0 and blocked <= HAND_BLOCK_TOL:
        # every knot reached inside the joint margins, the hand clear: joint speeds are the solver's job
        return plan, Q0, ok
    specs = {o.name: o.spec for o in problem.scene.objects}
    order = []
    for s in problem.segments:
        if s.obj is not None and s.obj not in order and s.obj in problem.X_WO_new:
            order.append(s.obj)
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in order}
    checked: dict[tuple[str, float], TurnCheck] = {}
    prefer: dict[str, tuple[list[float], bool]] = {}

    def check(name, a):
        key = (name, round(float((a + math.pi) % (2 * math.pi) - math.pi), 9))
        if key not in checked:
            checked[key] = turn_check(problem, kin, name, a, sp)
        return checked[key]

    def preferred(name):
        """The turns of ``name`` worth choosing among, and whether they are the hand-clear ones."""
        if name not in prefer:
            cands = symmetric_turns(specs.get(name), problem.X_WO_new[name], problem.X_WO_demo[name])
            cands = [a for a in cands if _kept(restrict, name, a)]
            prefer[name] = _preferred_turns([(a, check(name, a)) for a in cands]) if len(cands) > 1 else ([], False)
        return prefer[name]

    def allowed(name, a):
        if not _kept(restrict, name, a):
            return False
        r, need_clear = preferred(name)
        if not r or any(same_turn(a, b) for b in r):
            return True
        c = check(name, a)  # a heading off the grid (a cylinder turned as another object)
        return c.trackable and (c.hand_margin >= -HAND_BLOCK_TOL or not need_clear)

    fixed = {k: preferred(k)[0][0] for k in order if preferred(k)[0] and not allowed(k, turns[k])}
    if fixed:  # an object unreachable, or its hand blocked, at its default heading, not at another
        trial = dict(turns, **fixed)
        p = build_plan(problem, trial)
        sc, Q, o, bl = warm_start_score(p, kin, lim, margin, problem, sp)
        # the per-object checks' turns, unless the whole plan's warm start is worse under them and the
        # hand is not blocked under the default (the per-object track can lose a path the whole plan's
        # multi-branch warm start follows: a flip pad "untrackable" at its heading, every knot reached);
        # where it is blocked: if they lower its worst shortfall, or free the hand where the grasps of the
        # objects turned place it without blocking it more elsewhere (another object's blocked grasp,
        # which no turn frees, does not keep them off)
        if sc < best - 1e-9 or (blocked > HAND_BLOCK_TOL and (bl < blocked or (bl <= blocked and sum(
                _own_bad(problem, sp, p, Q, o, k) for k in fixed) < sum(
                _own_bad(problem, sp, plan, Q0, ok, k) for k in fixed)))):
            best, plan, Q0, ok, turns, blocked = sc, p, Q, o, trial, bl
        else:
            log.info("symmetry turns %s of the per-object checks kept off: warm-start score %.3g against %.3g",
                     {k: round(v, 3) for k, v in fixed.items()}, sc, best)
    # the few discrete equivalents (boxes) before the many headings of continuous ones (cylinders)
    order.sort(key=lambda k: yaw_symmetry(specs[k]) == 0.0 if k in specs else True)
    for name in order:
        if best < 10.0 or (budget is not None and budget.spent()):
            break
        X_new, X_demo = problem.X_WO_new[name], problem.X_WO_demo[name]
        cands = symmetric_turns(specs.get(name), X_new, X_demo)
        if len(cands) <= 1:
            continue
        if yaw_symmetry(specs[name]) == 0.0:
            # continuous: also the heading change of every other object's frame
            d = yaw_of(np.asarray(X_new) @ np.linalg.inv(np.asarray(X_demo)))
            for other, a in turns.items():
                if other != name:
                    dk = yaw_of(np.asarray(problem.X_WO_new[other]) @ np.linalg.inv(np.asarray(problem.X_WO_demo[other])))
                    cands.append(float((dk + a - d + math.pi) % (2 * math.pi) - math.pi))
        for a in cands:
            if budget is not None and not budget.take("candidate", candidate_work(plan.n)):
                break
            if same_turn(a, turns[name]) or not allowed(name, a):
                continue
            trial = dict(turns, **{name: a})
            p = build_plan(problem, trial)
            sc, Q, o, bl = warm_start_score(p, kin, lim, margin, problem, sp)
            if sc < best - 1e-9:
                best, plan, Q0, ok, turns, blocked = sc, p, Q, o, trial, bl
    log.info("symmetry turns %s (warm-start score %.3g)", {k: round(v, 3) for k, v in turns.items() if v}, best)
    if blocked > HAND_BLOCK_TOL and sp is not None:
        return _unblock(problem, kin, sp, (plan, Q0, ok), best, blocked, budget)
    return plan, Q0, ok


def _kept(restrict: dict[str, list[float]], name: str, a: float) -> bool:
    """Whether ``restrict`` keeps turn ``a`` (rad) of ``name`` (every turn of an object it does not name)."""
    return name not in restrict or any(same_turn(a, b) for b in restrict[name])


def _restricted(problem: TransferProblem, plan: Plan, restrict: dict[str, list[float]]) -> Plan:
    """``plan`` with each object of ``restrict`` whose turn it does not keep turned to the first it keeps."""
    moved = {k: v[0] for k, v in restrict.items() if not _kept(restrict, k, plan.symmetry_turn.get(k, 0.0))}
    return build_plan(problem, dict(plan.symmetry_turn, **moved), rolls=plan.grasp_roll) if moved else plan


def _unblock(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, start: PlanStart, score: float,
             blocked: float, budget: Budget | None) -> PlanStart:
    """Where the hand is blocked under ``start``'s grasps (``blocked`` m; ``score``, its warm start's):
    if the layout blocks an object whichever way round it is taken (:func:`blocked_objects`), the plan with
    the other grasps that free it (:func:`free_grasps`; the per-object checks, cheaper than scoring whole
    plans), so that the first solve is not spent on a hand no solver can move out of the object it is
    in; else, or where none frees it, the grasps turned about the fingers' axis (:func:`roll_grasps`)."""
    plan = start[0]
    found = blocked_objects(problem, kin, sp, {}, plan.grasp_roll) if budget is None or not budget.spent() else []
    alt = free_grasps(problem, kin, sp, plan, found, budget)[0] if found else None
    return alt if alt is not None else roll_grasps(problem, kin, sp, *start, score, blocked, budget)


#: rad, the turns of a grasp about the fingers' closing axis tried where the layout blocks the hand at the
#: demonstrated grasp (:func:`roll_grasps`), the smallest first
GRASP_ROLLS = (0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6)


def _hand_table_shortfall(problem: TransferProblem, plan: Plan, sp: SymbolicPanda, Q: np.ndarray) -> float:
    """m, how far the hand or link 7 reaches into the table at the contact knots of ``Q`` (the
    ``table_clearance`` rows there have bound 0 and follow the keyframes: a grasp turned flat over a low
    block puts the palm into the table)."""
    fam = TableClearance(plan, sp, problem.limits.clearance)
    g, rows = evaluate_numeric(fam, Q, sp)
    S = fam.hand.size
    it = np.asarray(rows.item, int)
    sel = ~plan.hand_vs_table[rows.knot] & (it < S) & fam.hand[np.minimum(it, S - 1)]
    return float(np.maximum(rows.lb[sel] - g[sel], 0.0).max(initial=0.0))


def _contact_unreached(plan: Plan, ok: np.ndarray) -> bool:
    """Whether the warm start (``ok``, per knot) leaves a knot of a Grasp / Use / Release run unreached
    (:func:`contact_chains`)."""
    ok = np.asarray(ok, bool)
    return any(not ok[ch.start:ch.stop].all() for ch in contact_chains(plan))


def roll_grasps(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, plan: Plan, Q0: np.ndarray,
                ok: np.ndarray, score: float, blocked: float, budget: Budget | None = None) -> PlanStart:
    """Where the layout blocks the hand at the demonstrated grasps whichever way round the objects are
    taken (``blocked`` m, :func:`warm_start_score`): the grasps turned about the fingers' closing axis.

    A parallel-jaw grasp holds its object between the same two faces whatever its turn about the axis
    joining the fingers, and retargeting keeps the object's own motion
    (:func:`~tbbf_planner.transfer.retarget.rolled_grasps`): a hand leaning over a block's edge can lean
    less, or more, away from the box beside it. Each grasped object, those whose own grasp is blocked
    first (a clear grasp turned cannot free another's: the keyframes fix the hand to the object held) and
    otherwise in the order of use, its turns :data:`GRASP_ROLLS` at each of its discrete symmetry turns, is
    scored like a symmetry turn; the first object's best is kept before the next is tried, an object's
    search stops at the first turn that frees its own grasp (for a grasp that was clear: that leaves nothing
    blocked; the smallest turn, the grasp nearest the demonstration's), and the search stops once nothing
    blocks. A candidate
    must leave the hand clear of the other objects and out of the table at its contact knots
    (:func:`_hand_table_shortfall`). An object's candidates are ranked by :func:`_roll_key`: first whether
    the hand is blocked where THAT grasp places it (so that a later object's blocked grasp does not hide
    the roll that frees this one), then whether it is blocked anywhere, then the warm-start score; the
    result wins over ``plan`` only if it frees more objects' grasps, or as many and is better (blocked
    anywhere, then the score). A candidate (or ``plan``) whose warm start leaves a Grasp / Use / Release
    knot unreached counts as blocked: its hand clearance there is measured on a posture off the keyframes. With
    ``budget``, no further candidate is scored once it is spent. Returns ``(plan, Q0, ok)``."""
    lim, margin = problem.panda_limits(), problem.limits.joint_margin
    specs = {o.name: o.spec for o in problem.scene.objects}
    grasped: list[str] = []
    for s in problem.segments:
        if s.therblig is Therblig.GRASP and s.obj in problem.X_WO_new and s.obj not in grasped:
            grasped.append(s.obj)
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}
    rolls: dict[str, float] = {}
    bad0 = blocked > HAND_BLOCK_TOL or _contact_unreached(plan, ok)
    start = (plan, Q0, ok, blocked, score)
    best = start
    # the objects whose own grasp is blocked first: turning a grasp that is clear cannot free another's
    # (the keyframes fix the hand to the object held), so it is tried only if something still blocks after
    own_bad = {n: _roll_key(problem, sp, n, *start)[0] for n in grasped}
    for name in sorted(grasped, key=lambda n: not own_bad[n]):
        sym = yaw_symmetry(specs[name]) if name in specs else 0.0
        alts = [turns.get(name, 0.0)]
        if sym > 0.0 and abs(sym - math.pi) < 1e-9:  # a box: its half turn too
            alts.append(float((alts[0] + 2 * math.pi) % (2 * math.pi) - math.pi))
        choice = None
        key_best = _roll_key(problem, sp, name, *best)
        # the smallest turn that frees this grasp (one that was clear: that frees everything) is kept, the
        # grasp nearest the demonstration's; the larger ones are not scored
        for tr, a in ((tr, a) for tr in alts for a in GRASP_ROLLS):
            if choice is not None and not key_best[0] and (own_bad[name] or not key_best[1]):
                break
            if budget is not None and not budget.take("candidate", candidate_work(plan.n)):
                break
            t_, r_ = dict(turns, **{name: tr}), dict(rolls, **{name: a})
            p = build_plan(problem, t_, rolls=r_)
            sc, Q, o, bl = warm_start_score(p, kin, lim, margin, problem, sp)
            bl = max(bl, _hand_table_shortfall(problem, p, sp, Q))
            key = _roll_key(problem, sp, name, p, Q, o, bl, sc)
            if key < key_best:
                best, key_best, choice = (p, Q, o, bl, sc), key, (t_, r_)
        if choice is not None:
            turns, rolls = choice
        if not key_best[1]:
            break
    if best[0] is not plan:
        # the objects freed one at a time: the result must free more of them than ``plan`` does, or as
        # many and be better overall (blocked anywhere, then the warm-start score)
        def overall(p, Q, o, bl, sc):
            own = sum(_roll_key(problem, sp, n, p, Q, o, bl, sc)[0] for n in grasped)
            return own, bl > HAND_BLOCK_TOL or _contact_unreached(p, o), sc

        if overall(*best) >= overall(plan, Q0, ok, blocked, score):
            best = start
    if best[0] is not plan:
        log.info("grasps turned about the fingers' axis %s (symmetry turns %s; warm-start score %.3g, hand %.1f mm "
                 "short of its clearance, was %.3g / %.1f mm%s)", {k: round(v, 3) for k, v in rolls.items()},
                 {k: round(v, 3) for k, v in turns.items() if v}, best[4], 1e3 * best[3], score, 1e3 * blocked,
                 ", blocked" if bad0 else "")
    return best[0], best[1], best[2]


def _own_knots(problem: TransferProblem, plan: Plan, name: str) -> np.ndarray:
    """``(N,)`` bool: the Grasp / Use / Release knots of ``plan`` at which ``name``'s grasp places the hand
    (:func:`_holder_at`): its own Grasp and what the hand does holding it, up to its Release."""
    out = np.zeros(plan.n, bool)
    for s in plan.knot_segments:
        if s.therblig in CONTACT and s.stop > s.start and _holder_at(problem, plan, s.start) == name:
            out[s.start:s.stop] = True
    return out


def _own_shortfall(problem: TransferProblem, plan: Plan, sp: SymbolicPanda, Q: np.ndarray, name: str) -> float:
    """m, the largest clearance shortfall at ``Q`` of the spheres the contact keyframes fix
    (:meth:`ObjectClearance.keyframe_fixed`) at the knots where ``name``'s grasp places the hand
    (:func:`_own_knots`)."""
    fam, g, rows = object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return 0.0
    sel = fam.keyframe_fixed(rows) & _own_knots(problem, plan, name)[rows.knot]
    return float(np.maximum(rows.lb[sel] - g[sel], 0.0).max(initial=0.0))


def _roll_key(problem: TransferProblem, sp: SymbolicPanda, name: str, plan: Plan, Q: np.ndarray, ok: np.ndarray,
              blocked: float, score: float) -> tuple[bool, bool, float]:
    """How :func:`roll_grasps` ranks a plan for the grasp of ``name`` (lower is better): whether the hand is
    blocked (or a knot unreached) where that grasp places it (:func:`_own_knots`), whether it is anywhere
    (``blocked`` m, the plan's; an unreached Grasp / Use / Release knot), then the warm-start ``score``.
    Another object's grasp blocked under every candidate does not hide the candidate that frees this one."""
    anywhere = blocked > HAND_BLOCK_TOL or _contact_unreached(plan, ok)
    return anywhere and _own_bad(problem, sp, plan, Q, ok, name), anywhere, score


def _own_bad(problem: TransferProblem, sp: SymbolicPanda, plan: Plan, Q: np.ndarray, ok: np.ndarray,
             name: str) -> bool:
    """Whether, at the warm start ``Q`` (``ok`` per knot), the hand is blocked
    (:func:`_own_shortfall`) or a knot unreached where ``name``'s grasp places it (:func:`_own_knots`)."""
    own = _own_knots(problem, plan, name)
    return _own_shortfall(problem, plan, sp, Q, name) > HAND_BLOCK_TOL or not np.asarray(ok, bool)[own].all()


def alternative_plans(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, plan: Plan, limit: int = 2,
                      memo: dict | None = None, budget: Budget | None = None) -> list[PlanStart]:
    """Up to ``limit`` other plans than ``plan`` for a retry after a failed solve, best warm start first
    (:func:`warm_start_score`), each ``(plan, Q0, ok)``: every combination of the turns of the objects
    with a discrete symmetry (a box's half turn) that a Grasp / Use / Release acts on, each among its
    reachable turns whose hand clears the other objects (:func:`turn_check`; the reachable ones where
    none clears); the other objects keep ``plan``'s turns. With ``budget``, no further combination is scored
    once it is spent."""
    if limit <= 0:
        return []
    specs = {o.name: o.spec for o in problem.scene.objects}
    base = dict(plan.symmetry_turn)
    names, options = [], []
    for name in _contact_objects(problem):
        if name not in specs or yaw_symmetry(specs[name]) == 0.0:  # continuous (a cylinder): keeps its heading
            continue
        checks = object_turn_checks(problem, kin, name, sp, memo, plan.grasp_roll)
        if len(checks) <= 1:
            continue
        ok, _ = _preferred_turns(checks)
        if ok:
            names.append(name)
            options.append(ok)
    lim = problem.panda_limits()
    scored = []
    for combo in itertools.product(*options):
        if budget is not None and not budget.take("candidate", candidate_work(plan.n)):
            break
        if all(same_turn(a, base.get(k, 0.0)) for k, a in zip(names, combo)):
            continue
        p = build_plan(problem, dict(base, **dict(zip(names, combo))), rolls=plan.grasp_roll)
        sc, Q, o, _ = warm_start_score(p, kin, lim, problem.limits.joint_margin, problem, sp)
        scored.append((sc, len(scored), p, Q, o))
    scored.sort(key=lambda x: x[:2])
    return [(p, Q, o) for _, _, p, Q, o in scored[:limit]]


def _holder(problem: TransferProblem, name: str) -> str | None:
    """The object whose grasp places the hand at the contact runs on ``name``: ``name`` itself where a
    Grasp takes it, else the object last grasped before the first Grasp / Use / Release on ``name`` (a held
    tool meeting its target); None where nothing is held there."""
    held = None
    for s in problem.segments:
        if s.therblig is Therblig.GRASP and s.obj == name:
            return name
        if s.therblig is Therblig.GRASP and s.obj in problem.X_WO_new:
            held = s.obj
        elif s.obj == name and s.therblig in CONTACT:
            return held
    return held


def _holder_at(problem: TransferProblem, plan: Plan, knot: int) -> str | None:
    """The object whose grasp places the hand at ``knot`` of ``plan``: that of the last Grasp at or before
    its segment (None: no Grasp before it, or the knot is none)."""
    if not 0 <= knot < plan.n:
        return None
    for s in reversed(plan.knot_segments[:int(plan.seg[knot]) + 1]):
        if s.therblig is Therblig.GRASP:
            return s.obj if s.obj in problem.X_WO_new else None
    return None


def _blocking_holder(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, plan: Plan, name: str,
                     turn: float, rolls: dict[str, float]) -> str | None:
    """The object whose grasp places the hand where ``name``'s contact runs are blocked under ``plan``'s
    grasps (``turn``, ``rolls``): the holder at the knot of the smallest margin (:func:`turn_check`), else
    :func:`_holder`. An object acted on under two grasps (a pad that takes one block, then another) is
    blocked under one of them; turning the other grasp cannot free it."""
    c = turn_check(problem, kin, name, turn, sp, rolls)
    held = _holder_at(problem, plan, c.knot) if c.trackable and c.knot >= 0 else None
    return held if held is not None else _holder(problem, name)


def _search_grasps(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, name: str, holder: str | None,
                   turns: dict[str, float], base: dict[str, float], plan_rolls: dict[str, float], others: list[str],
                   tried: list[dict], budget: Budget | None, loose: bool
                   ) -> tuple[tuple[float, dict] | None, bool, tuple[float, dict] | None]:
    """:func:`free_grasps`' search for one blocked object ``name`` under the grasp rolls ``base`` (object
    -> rad, nonzero only): the grid of its symmetry turns times the rolls of ``holder``'s grasp, then the
    rolls between two of the grid's (:func:`_roll_between`). A grasp whose rolls differ from
    ``plan_rolls`` must also keep the hand clear at the contact runs of ``others``. Each grasp checked is
    appended to ``tried``. With ``loose``, the first grasp :func:`turn_check` calls untrackable that
    :func:`keyframe_check` finds with every keyframe reached and the hand clear (and ``others`` clear,
    tracked or knot by knot) is kept aside. Returns ``(found, complete, aside)``: the grasp that frees
    ``name`` (``(turn, rolls)``) or None, whether the budget let every grasp be checked, the grasp kept
    aside or None."""
    spec = next((o.spec for o in problem.scene.objects if o.name == name), None)
    cands = symmetric_turns(spec, problem.X_WO_new[name], problem.X_WO_demo[name])
    memo: dict[float, tuple[float, str | None]] = {}

    def turned(r):
        return {k: v for k, v in dict(base, **({holder: r} if holder else {})).items() if v}

    def others_at(r):
        """The smallest hand margin of ``others`` under the holder's roll ``r``, and the first blocked."""
        if r not in memo:
            ms = [(_margin(turn_check(problem, kin, o, turns.get(o, 0.0), sp, turned(r))), o) for o in others]
            memo[r] = (min((m for m, _ in ms), default=math.inf),
                       next((o for m, o in ms if m < -HAND_BLOCK_TOL), None))
        return memo[r]

    def check(a, r, between=False):
        c = turn_check(problem, kin, name, a, sp, turned(r))
        tried.append({"turn_rad": float(a), "roll_rad": float(r), "trackable": c.trackable,
                      "hand_margin_m": c.hand_margin if c.trackable else None, "against": c.against})
        if base != plan_rolls:
            tried[-1]["rolls"] = turned(r)
        if between:
            tried[-1]["between"] = True
        return c

    def knot_clear(o, a, r):
        """Whether ``o`` at turn ``a`` under roll ``r`` reaches every keyframe with the hand clear, knot
        by knot (:func:`keyframe_check`; one check of the budget)."""
        if budget is not None and not budget.take("check", check_work()):
            return False
        k = keyframe_check(problem, kin, o, a, sp, turned(r))
        return k is not None and k.hand_margin >= -HAND_BLOCK_TOL

    def aside_ok(a, r):
        if not knot_clear(name, a, r):
            return False
        for o in others:
            c = turn_check(problem, kin, o, turns.get(o, 0.0), sp, turned(r))
            if not _clear(c) and (c.trackable or not knot_clear(o, turns.get(o, 0.0), r)):
                return False
        return True

    found, complete, aside, grid = None, True, None, {a: {} for a in cands}
    for r in ((0.0,) + GRASP_ROLLS) if holder is not None else (0.0,):
        for a in cands:
            if budget is not None and not budget.take("check", check_work()):
                complete = False
                break
            c = check(a, r)
            grid[a][r] = _margin(c)
            if not _clear(c):
                if loose and aside is None and not c.trackable and aside_ok(a, r):
                    aside = (a, turned(r))
                    tried[-1]["keyframes_clear"] = True
                continue
            if turned(r) != plan_rolls:  # a turned grasp: the others it places clear
                bad = others_at(r)[1]
                if bad is not None:
                    tried[-1]["blocks"] = bad
                    continue
            found = (a, turned(r))
            break
        if found is not None or not complete:
            break
    for a in cands if found is None and complete and others else ():
        def own(r, a=a):
            c = check(a, r, between=True)
            if _clear(c) and others_at(r)[1] is not None:
                tried[-1]["blocks"] = others_at(r)[1]
            return _margin(c)

        r, complete = _roll_between(own, lambda r: others_at(r)[0], grid[a], budget)
        if r is not None:
            found = (a, turned(r))
        if r is not None or not complete:
            break
    return found, complete, aside


def free_grasps(problem: TransferProblem, kin: PandaKinematics, sp: SymbolicPanda, plan: Plan, blocked: list[dict],
                budget: Budget | None = None) -> tuple[PlanStart | None, list[dict]]:
    """Other grasps for the objects the layout blocks under ``plan``'s grasps (``blocked``: entries of
    :func:`blocked_objects` with ``plan``'s turns about the fingers' axis).

    An object's grasps are its symmetry turns (:func:`~tbbf_planner.transfer.symmetry.symmetric_turns`: a
    box from its other side) times the turns of the grasp that places the hand where it is blocked
    (:func:`_blocking_holder`) about the fingers' axis, none and :data:`GRASP_ROLLS` (the smallest first). They are
    checked in that order (:func:`turn_check`) until one keeps the hand clear at the object's contact runs,
    and, where it turns a grasp, also at those of the other objects acted on with the same grasp (each at
    its turn in ``plan``). Where no grasp of the grid does, the rolls between two neighbouring rolls of
    the grid at which the object and those others trade places (one clear, the other blocked) are
    searched (:func:`_roll_between`): a grasp that leans just enough away from the obstacle at the pick
    and not yet into it at the placement. Where ``plan`` also turns other grasps than that one (a roll
    chosen for another object, which can put a keyframe of this one out of reach), the same search is
    repeated with those grasps as demonstrated; a grasp found so must keep the hand clear at every other
    object's contact runs. Last, where neither search frees the object: the first grasp that
    :func:`turn_check` calls untrackable but whose keyframes inverse kinematics reaches one by one with
    the hand clear (:func:`keyframe_check`, the other objects' runs clear too): the whole plan's solve,
    whose warm start follows several IK branches, judges it. With ``budget``, no grasp is checked once it
    is spent (each check, tracked or knot by knot, is charged; the inverse kinematics is charged by the
    solve's kinematics).

    Returns ``(start, still)``: ``start``, the plan with the freed objects' grasps and its warm start
    (``(plan, Q0, ok)``, :func:`warm_start_score`), or None where no object was freed; ``still``, the
    entries of ``blocked`` that no grasp freed, each with ``grasps`` (``turn_rad``, ``roll_rad``,
    ``trackable``, ``hand_margin_m`` (``None`` where not trackable), ``against``, ``between`` (a roll off
    the grid), ``rolls`` (the grasps' rolls where the others are as demonstrated), and ``blocks``, the
    other object whose contact runs a grasp that clears this one leaves blocked) and ``complete``
    (whether every grasp was checked before the budget ran out)."""
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}  # a plan keeps only turns other than 0
    rolls = {k: v for k, v in plan.grasp_roll.items() if v}
    contact = _contact_objects(problem)
    freed, still = [], []
    for b in blocked:
        name = b["object"]
        holder = _blocking_holder(problem, kin, sp, plan, name, turns.get(name, 0.0), rolls)
        same = [o for o in contact if o != name and _holder(problem, o) == holder] if holder is not None else []
        bases = [(rolls, same)]
        if any(k != holder for k in rolls):  # the other grasps as demonstrated, every other object clear
            bases.append(({k: v for k, v in rolls.items() if k == holder}, [o for o in contact if o != name]))
        tried: list[dict] = []
        found, aside = None, None
        for base, others in bases:
            found, complete, a_ = _search_grasps(problem, kin, sp, name, holder, turns, base, rolls, others, tried,
                                                 budget, aside is None)
            aside = aside or a_
            if found is not None or not complete:
                break
        how = "keeps it clear"
        if found is None and aside is not None:
            found, how = aside, "keeps it clear at every keyframe, reached knot by knot (untracked: the solve judges it)"
        if found is None:
            still.append(dict(b, grasps=tried, complete=complete))
            continue
        turns[name], rolls = found
        freed.append(name)
        log.info("%s: blocked under its grasp (hand %.1f mm short of its clearance from %s); the grasp at symmetry "
                 "turn %.3f rad, turned %s about the fingers' axis, %s", name, -1e3 * b["hand_margin_m"],
                 b["against"], found[0], {k: round(v, 3) for k, v in found[1].items()}, how)
    if not freed:
        return None, still
    p = build_plan(problem, turns, rolls=rolls)
    _, Q, ok, _ = warm_start_score(p, kin, problem.panda_limits(), problem.limits.joint_margin, problem, sp)
    return (p, Q, ok), still
