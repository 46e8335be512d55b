"""``solve(problem) -> TransferResult``: retarget, choose the symmetric grasps, warm start, optimise,
report; on failure retry with the next-best grasps, then diagnose.

Config → Solver → Result: a :class:`TransferProblem` goes in; a :class:`TransferResult` with a
:class:`TransferStatus` always comes out (never a traceback for bad input or an infeasible layout).
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tbbf_planner.errors import TbbfError, ValidationError

__all__ = ["TransferStatus", "TransferResult", "solve", "warm_start"]

log = logging.getLogger(__name__)


class TransferStatus(enum.Enum):
    """Outcome of a transfer solve."""

    SOLVED = "solved"                        #: every constraint family satisfied (the report says so)
    INFEASIBLE = "infeasible"                #: the solver found (or the report shows) no feasible path
    ITERATION_LIMIT = "iteration_limit"      #: stopped by the iteration / time limit, constraints violated
    NUMERICAL_FAILURE = "numerical_failure"  #: the solver failed for numerical reasons
    INVALID_INPUT = "invalid_input"          #: the problem did not validate (see ``message``)


@dataclass(frozen=True, eq=False)
class TransferResult:
    """Result of :func:`solve`.

    Attributes:
        status: :class:`TransferStatus` (always present).
        path: the :class:`tbbf_planner.trajectory.JointPath` (None for INVALID_INPUT); for a failed solve,
            the iterate the solver stopped at, for inspection.
        report: the :class:`tbbf_planner.transfer.report.ConstraintReport` (None for INVALID_INPUT).
        stats: solver statistics (back-end, raw status, iterations, times in s, knots, rows).
        message: one line saying what happened (and which segments / families block, if any).
        blocking: for a failed solve, ``{"segments": [...], "families": [...], "unreachable_keyframes":
            [...], "blocked_objects": [...]}`` (the objects whose demonstrated grasp the layout's other
            objects block whichever way round, :func:`blocked_objects`) and, with the diagnosis,
            ``"families_blocking"`` (violated families whose removal
            alone makes it feasible) and ``"families_conflicting"`` (satisfied families whose removal
            alone does: what the violated ones are up against), see :func:`_diagnose`.
    """

    status: TransferStatus
    path: Any = None
    report: Any = None
    stats: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    blocking: dict[str, list] = field(default_factory=dict)
    #: ``evaluate(Q) -> ConstraintReport``: the same families, evaluated at other knot configurations
    #: (e.g. where the timed trajectory passes each knot); None for INVALID_INPUT
    evaluate: Any = field(default=None, repr=False, compare=False)
    #: ``clearance_at(Q (M, 7), knot (M,)) -> (M,)`` m: the clearance of configurations lying in the knot
    #: intervals starting at ``knot``, against the full clearance (see
    #: :func:`tbbf_planner.transfer.constraints.sample_clearance`); for the retiming's path check
    clearance_at: Any = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status is TransferStatus.SOLVED

    def to_dict(self) -> dict:
        return {"status": self.status.value, "message": self.message, "stats": self.stats,
                "blocking": self.blocking}


def warm_start(plan, kin, lim=None, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """IK of the retargeted reference poses along the knots, starting from the demonstration's first
    configuration: ``(Q0 (N, 7), ok (N,))``.

    First :meth:`PandaKinematics.ik_track` (continuous, no restarts). Where it loses the path — a
    retargeted segment whose hand turns further than the demonstration's posture allows, so the tracked
    branch runs into a joint limit although another branch reaches every knot — :func:`_branch_warm_start`
    chooses, knot by knot, among several IK branches the sequence with the smallest joint jumps. A
    tracked knot closer than ``margin`` rad to a joint limit counts as lost (the solver's bounds would
    clip it off its pose)."""
    r = kin.ik_track(plan.X_ref, plan.q_demo[0], max_joint_step=1.0, stop_on_failure=True)
    Q, ok = np.asarray(r.q), np.asarray(r.ok)
    if margin > 0.0:
        lo, hi = np.asarray(kin.lower) + margin - 1e-6, np.asarray(kin.upper) - margin + 1e-6
        ok = ok & ((Q >= lo) & (Q <= hi)).all(axis=1)
    if ok.all():
        return Q, ok
    return _branch_warm_start(plan, kin, Q, ok, lim, margin)


#: candidate IK branches kept per knot by :func:`_branch_warm_start`
N_BRANCHES = 4


def _branch_warm_start(plan, kin, Q_track, ok_track, lim=None, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Multi-branch warm start: per knot a few IK solutions (the tracked one, one seeded by the
    demonstration's posture at that knot, ones propagated forward and backward from the neighbours'
    candidates, random restarts where none converged), then dynamic programming over knots for the
    sequence with the least joint motion, joint-speed excess (at the demonstration's timing) and joint
    limit proximity. Returns ``(Q (N, 7), ok (N,))``."""
    n = plan.n
    lo, hi = np.asarray(kin.lower), np.asarray(kin.upper)
    dq_max = np.asarray(lim.dq_max) if lim is not None else np.full(7, 2.5)
    kw = dict(restarts=0, max_iters=15, margin=max(margin, 1e-4))

    def add(lst, q):
        if all(np.abs(q - c).max() > 0.05 for c in lst) and len(lst) < N_BRANCHES:
            lst.append(q)

    cands: list[list[np.ndarray]] = [[] for _ in range(n)]
    for k in range(n):
        if ok_track[k]:
            add(cands[k], Q_track[k])
        r = kin.ik(plan.X_ref[k], plan.q_demo[k], **kw)
        if r.ok:
            add(cands[k], r.q)
    for k in range(1, n):  # forward propagation
        for c in list(cands[k - 1]):
            r = kin.ik(plan.X_ref[k], c, **kw)
            if r.ok:
                add(cands[k], r.q)
    for k in range(n - 2, -1, -1):  # backward propagation
        for c in list(cands[k + 1]):
            r = kin.ik(plan.X_ref[k], c, **kw)
            if r.ok:
                add(cands[k], r.q)
    free = np.zeros(n, bool)
    free[np.asarray(plan.free, int)] = True
    reached = np.array([len(c) > 0 for c in cands])
    for k in np.flatnonzero(~reached & ~free):  # a pose-constrained knot: try harder
        r = kin.ik(plan.X_ref[k], kin.q_nominal, restarts=8, margin=max(margin, 1e-4))
        if r.ok:
            cands[k].append(r.q)
    Q, ok = _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max)
    # a contact chain the chosen sequence does not follow (a knot unreached or a branch switch inside
    # it): knot-by-knot IK may have lost a path that tracking the whole chain from other starting
    # postures follows (another wrist branch, say); its joint path joins the candidates, and so do the
    # knots after and before it continued on that branch, then the sequence is chosen again
    tracked = 0
    for seg in contact_chains(plan):
        if ok[seg.start:seg.stop].all():
            continue
        for path in track_segment(plan, kin, seg, margin=max(margin, 1e-4), dq_max=dq_max, max_paths=2):
            tracked += 1
            for k, q in zip(range(seg.start, seg.stop), path):
                if all(np.abs(q - c).max() > 0.05 for c in cands[k]):
                    cands[k].append(q)
            for q, ends in ((path[-1], range(seg.stop, n)), (path[0], range(seg.start - 1, -1, -1))):
                for k in ends:  # continue the branch until IK loses it or it meets a known candidate
                    r = kin.ik(plan.X_ref[k], q, **kw)
                    if not r.ok or any(np.abs(r.q - c).max() <= 0.05 for c in cands[k]):
                        break
                    cands[k].append(r.q)
                    q = r.q
    if tracked:
        Q, ok = _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max)
    log.info("branch warm start: %d of %d knots ok, %d segment paths tracked (knot-by-knot tracking: %d)",
             int(ok.sum()), n, tracked, int(ok_track.sum()))
    return Q, ok


def _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max) -> tuple[np.ndarray, np.ndarray]:
    """Dynamic programming over the knots' IK candidates ``cands`` (a list per knot) for the sequence
    with the least joint motion, joint-speed excess at the demonstration's timing and joint-limit
    proximity: ``(Q (N, 7), ok (N,))``, ok where a knot was reached without a jump over 1 rad."""
    n = plan.n
    reached = np.array([len(c) > 0 for c in cands])
    # a free knot (Transport, Rest, Delay) whose blended reference is out of reach carries only a cost:
    # it is left out of the branch choice and interpolated in joint space between its neighbours
    use = np.flatnonzero(reached | ~free)
    if use.size == 0:
        return np.asarray(Q_track, float), np.zeros(n, bool)
    # an unreachable keyframe / path knot: the tracked attempt, flagged
    C = [np.array(cands[k]) if reached[k] else np.asarray(Q_track[k])[None] for k in use]
    span = hi - lo

    def node(i):
        inside = np.maximum(np.maximum(lo + 0.1 - C[i], C[i] - hi + 0.1), 0.0).sum(axis=1)
        return 10.0 * inside + (0.0 if reached[use[i]] else 100.0)

    cost = [node(0)]
    back = []
    for i in range(1, use.size):
        d = np.abs(C[i][None, :, :] - C[i - 1][:, None, :])  # (prev, cur, 7)
        v = d / max(float(plan.t[use[i]] - plan.t[use[i - 1]]), 1e-3) / dq_max
        edge = (np.maximum(v - 0.8, 0.0) ** 2).sum(-1) * 10.0 + ((d / span) ** 2).sum(-1)
        tot = cost[-1][:, None] + edge
        b = np.argmin(tot, axis=0)
        back.append(b)
        cost.append(tot[b, np.arange(len(C[i]))] + node(i))
    j = int(np.argmin(cost[-1]))
    pick = [j]
    for i in range(use.size - 1, 0, -1):
        j = int(back[i - 1][j])
        pick.append(j)
    pick.reverse()
    Qu = np.array([C[i][j] for i, j in enumerate(pick)])
    Q = np.empty((n, 7))
    for jnt in range(7):
        Q[:, jnt] = np.interp(plan.t, plan.t[use], Qu[:, jnt])
    jumps = np.r_[0.0, np.abs(np.diff(Q, axis=0)).max(axis=1)]
    return Q, (reached | free) & (jumps <= 1.0)


def _warm_start_score(plan, kin, lim, margin: float, problem=None, sp=None
                      ) -> tuple[float, np.ndarray, np.ndarray, float]:
    """How hard a plan's warm start looks: ``(score, Q0, ok, blocked)``; lower is better. Inverse-kinematics
    failures dominate, then postures inside the joint margin, then (with ``problem`` and ``sp``) how deep
    the arm's spheres reach into the other objects (``100`` per metre summed over the sphere-object pairs:
    a grasp from the side of a box that leaves the wrist in a can), then joint speeds over the datasheet
    limits at the demonstration's timing, then how far the hands turn from the demonstration (a tie-break).
    ``blocked`` (m) is the largest clearance shortfall of the hand (and link 7) at a Grasp / Use / Release
    knot: there the hand follows the object-relative keyframes, so no solver can move it out."""
    Q, ok = warm_start(plan, kin, lim, margin)
    lo, hi = np.asarray(lim.q_min) + margin, np.asarray(lim.q_max) - margin
    inside = np.maximum(np.maximum(lo - Q, Q - hi), 0.0).sum()
    v = np.abs(np.diff(Q, axis=0)) / np.diff(plan.t)[:, None] / np.asarray(lim.dq_max)
    over = np.maximum(v - 1.0, 0.0).sum()
    turn = sum(abs(a) for a in plan.symmetry_turn.values())
    clash, blocked = _clearance_shortfall(problem, plan, sp, Q) if problem is not None and sp is not None \
        else (0.0, 0.0)
    score = 100.0 * float((~ok).sum()) + 10.0 * float(inside) + 100.0 * clash + float(over) + 1e-3 * turn
    return score, Q, ok, blocked


def _clearance_shortfall(problem, plan, sp, Q) -> tuple[float, float]:
    """``(total, fixed)`` m: the object-clearance shortfall of ``Q`` summed over its sphere-object pairs,
    and the largest among the spheres the contact keyframes fix (:meth:`ObjectClearance.keyframe_fixed`)."""
    fam, g, rows = _object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return 0.0, 0.0
    short = np.maximum(rows.lb - g, 0.0)
    return float(short.sum()), float(short[fam.keyframe_fixed(rows)].max(initial=0.0))


def _object_clearance_rows(problem, plan, sp, Q):
    """``(family, g, rows)``: the numeric :class:`ObjectClearance` rows of ``Q`` (``None`` thrice without
    obstacles)."""
    from tbbf_planner.transfer.constraints import ObjectClearance, evaluate_numeric

    if not any(plan.obstacles):
        return None, None, None
    fam = ObjectClearance(plan, sp, problem.limits.clearance)
    return (fam, *evaluate_numeric(fam, Q, sp))


def contact_chains(plan, obj: str | None = None) -> list:
    """Runs of Grasp / Use / Release segments (in knots) that follow one another with no free knot
    between them (a flip's Use and the Release after it), each as one :class:`Segment` spanning the run
    (therblig and object of its first segment): the arm cannot change its IK branch inside a run. With
    ``obj``, only the runs with a segment acting on ``obj``."""
    from tbbf_planner.therbligs import Segment
    from tbbf_planner.transfer.retarget import CONTACT

    runs: list[list] = []
    for s in plan.knot_segments:
        if s.therblig not in CONTACT:
            continue
        if runs and runs[-1][-1].stop == s.start:
            runs[-1].append(s)
        else:
            runs.append([s])
    return [Segment(r[0].therblig, r[0].start, r[-1].stop, r[0].obj) for r in runs
            if obj is None or any(s.obj == obj for s in r)]


def track_segment(plan, kin, seg, *, margin: float = 1e-4, dq_max=None, seeds: int = 8,
                  q_start=None, max_paths: int = 1) -> list[np.ndarray]:
    """Joint paths ``(stop - start, 7)`` along which inverse kinematics follows a contact segment's
    retargeted poses (keyframes and path) continuously: every knot reached with the joints ``margin`` rad
    inside their limits, and joint steps between knots within ``dq_max`` at the demonstration's timing.
    Tracking starts at the segment's first knot from ``q_start``, the demonstration's posture, then
    ``seeds`` seeded random postures; up to ``max_paths`` distinct paths are returned ([] if none)."""
    ks = np.arange(seg.start, seg.stop)
    lo, hi = np.asarray(kin.lower) + margin, np.asarray(kin.upper) - margin
    dq_max = np.full(7, np.inf) if dq_max is None else np.asarray(dq_max, float)
    rng = np.random.default_rng(int(seg.start))
    starts = [q for q in (q_start, plan.q_demo[ks[0]]) if q is not None]
    starts += [rng.uniform(lo, hi) for _ in range(seeds)]
    tried: list[np.ndarray] = []
    paths: list[np.ndarray] = []
    for q0 in starts:
        r = kin.ik(plan.X_ref[ks[0]], q0, restarts=0, max_iters=60, margin=margin)
        if not r.ok or any(np.abs(r.q - c).max() < 0.05 for c in tried):
            continue
        tried.append(r.q)
        path, good = [r.q], True
        for k in ks[1:]:
            r = kin.ik(plan.X_ref[k], path[-1], restarts=0, max_iters=60, margin=margin)
            step = np.abs(r.q - path[-1]) / max(float(plan.t[k] - plan.t[k - 1]), 1e-3)
            if not r.ok or (step > dq_max).any():
                good = False
                break
            path.append(r.q)
        if good:
            paths.append(np.array(path))
            if len(paths) >= max_paths:
                break
    return paths


def segment_trackable(plan, kin, seg, *, margin: float = 1e-4, dq_max=None, seeds: int = 8,
                      q_start=None) -> bool:
    """Whether :func:`track_segment` finds a joint path along a contact segment."""
    return bool(track_segment(plan, kin, seg, margin=margin, dq_max=dq_max, seeds=seeds, q_start=q_start))


#: m: a clearance shortfall of the hand (or link 7) larger than this at a Grasp / Use / Release knot
#: marks a symmetry turn as blocked (:func:`turn_check`)
HAND_BLOCK_TOL = 1e-3


def _same_turn(a: float, b: float) -> bool:
    """Whether two turns about z (rad) are the same rotation (``pi`` and ``-pi`` are)."""
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi) < 1e-9


class TurnCheck(NamedTuple):
    """An object's symmetry turn checked by :func:`turn_check`: IK follows its contact runs
    (``trackable``); the smallest clearance margin there (m, negative: short of the clearance) of the
    spheres the keyframes fix, and the object it is against."""

    trackable: bool
    hand_margin: float
    against: str | None = None


def turn_check(problem, kin, name: str, turn: float, sp=None, rolls=None) -> TurnCheck:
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
    from tbbf_planner.transfer.retarget import build_plan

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
    fam, g, rows = _object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return TurnCheck(True, math.inf)
    in_chain = np.zeros(plan.n, bool)
    for ch in chains:
        in_chain[ch.start:ch.stop] = True
    sel = np.flatnonzero(in_chain[rows.knot] & fam.keyframe_fixed(rows))
    if sel.size == 0:
        return TurnCheck(True, math.inf)
    m = g[sel] - rows.lb[sel]
    j = int(np.argmin(m))
    return TurnCheck(True, float(m[j]), str(rows.other[sel[j]]))


def _contact_objects(problem) -> list[str]:
    """The objects a Grasp / Use / Release acts on (with a new pose), in the order they are first used."""
    from tbbf_planner.transfer.retarget import CONTACT

    out: list[str] = []
    for s in problem.segments:
        if s.obj is not None and s.obj not in out and s.therblig in CONTACT and s.obj in problem.X_WO_new:
            out.append(s.obj)
    return out


def object_turn_checks(problem, kin, name: str, sp=None, memo: dict | None = None,
                       rolls=None) -> list[tuple[float, TurnCheck]]:
    """Every symmetry turn of object ``name`` worth trying
    (:func:`tbbf_planner.transfer.retarget.symmetric_turns`, preferred first), each with its
    :func:`turn_check`. ``memo`` (a dict kept by the caller, per problem and ``sp``) saves repeating them."""
    from tbbf_planner.transfer.retarget import symmetric_turns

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


def reachable_turns(problem, kin) -> dict[str, list[float]]:
    """Per object acted on by a Grasp / Use / Release, its symmetry turns
    (:func:`tbbf_planner.transfer.retarget.symmetric_turns`, preferred first) under which inverse kinematics
    follows every keyframe and path pose fixed relative to it continuously, inside the problem's joint
    margins and at joint speeds within the limits (:func:`turn_check`). An object mapped to ``[]`` cannot
    be acted on as demonstrated at its new pose whatever grasp its symmetry allows: the layout is
    unreachable."""
    return {name: [a for a, c in object_turn_checks(problem, kin, name) if c.trackable]
            for name in _contact_objects(problem)}


def blocked_objects(problem, kin, sp, memo: dict | None = None, rolls=None) -> list[dict]:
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


def choose_symmetry(problem, kin, plan=None, sp=None):
    """The plan whose symmetric object frames give the best-looking warm start.

    Retargeting first takes, per object, the symmetric equivalent of its new pose nearest the
    demonstrated heading (:func:`tbbf_planner.transfer.retarget.symmetric_frame`). When that warm start
    shows unreachable knots or postures inside the joint margins, or (with ``sp``) a hand inside another
    object at a contact knot, each object's symmetric equivalents are checked (:func:`turn_check`): those
    under which every keyframe and path pose of the object is reachable and the hand clears the other
    objects there are preferred, then those merely reachable — a flip turned the other way round, a box
    grasped from its other side, away from the cereal box beside it. Then the other symmetric
    equivalents of the objects the segments act on are tried, one object at a time in the order they are
    used, discrete symmetries first (a box: its half turn; a cylinder: a grid of headings, and the
    headings of the other objects' frames, so that a held tool meets its target as turned as it was
    grasped). Returns ``(plan, Q0, ok)``."""
    from tbbf_planner.transfer.retarget import _yaw, build_plan, symmetric_turns, yaw_symmetry

    lim = problem.panda_limits()
    margin = problem.limits.joint_margin
    plan = plan if plan is not None else build_plan(problem)
    best, Q0, ok, blocked = _warm_start_score(plan, kin, lim, margin, problem, sp)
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
            prefer[name] = _preferred_turns([(a, check(name, a)) for a in cands]) if len(cands) > 1 else ([], False)
        return prefer[name]

    def allowed(name, a):
        r, need_clear = preferred(name)
        if not r or any(_same_turn(a, b) for b in r):
            return True
        t, c, _ = check(name, a)  # a heading off the grid (a cylinder turned as another object)
        return t and (c >= -HAND_BLOCK_TOL or not need_clear)

    fixed = {k: preferred(k)[0][0] for k in order if preferred(k)[0] and not allowed(k, turns[k])}
    if fixed:  # an object unreachable, or its hand blocked, at its default heading, not at another
        trial = dict(turns, **fixed)
        p = build_plan(problem, trial)
        sc, Q, o, bl = _warm_start_score(p, kin, lim, margin, problem, sp)
        best, plan, Q0, ok, turns, blocked = sc, p, Q, o, trial, bl
    # the few discrete equivalents (boxes) before the many headings of continuous ones (cylinders)
    order.sort(key=lambda k: yaw_symmetry(specs[k]) == 0.0 if k in specs else True)
    for name in order:
        if best < 10.0:
            break
        X_new, X_demo = problem.X_WO_new[name], problem.X_WO_demo[name]
        cands = symmetric_turns(specs.get(name), X_new, X_demo)
        if len(cands) <= 1:
            continue
        if yaw_symmetry(specs[name]) == 0.0:
            # continuous: also the heading change of every other object's frame
            d = _yaw(np.asarray(X_new) @ np.linalg.inv(np.asarray(X_demo)))
            for other, a in turns.items():
                if other != name:
                    dk = _yaw(np.asarray(problem.X_WO_new[other]) @ np.linalg.inv(np.asarray(problem.X_WO_demo[other])))
                    cands.append(float((dk + a - d + math.pi) % (2 * math.pi) - math.pi))
        for a in cands:
            if _same_turn(a, turns[name]) or not allowed(name, a):
                continue
            trial = dict(turns, **{name: a})
            p = build_plan(problem, trial)
            sc, Q, o, bl = _warm_start_score(p, kin, lim, margin, problem, sp)
            if sc < best - 1e-9:
                best, plan, Q0, ok, turns, blocked = sc, p, Q, o, trial, bl
    log.info("symmetry turns %s (warm-start score %.3g)", {k: round(v, 3) for k, v in turns.items() if v}, best)
    if blocked > HAND_BLOCK_TOL and sp is not None:
        return roll_grasps(problem, kin, sp, plan, Q0, ok, best, blocked)
    return plan, Q0, ok


#: rad, the turns of a grasp about the fingers' closing axis tried where the layout blocks the hand at the
#: demonstrated grasp (:func:`roll_grasps`), the smallest first
GRASP_ROLLS = (0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6)


def _hand_table_shortfall(problem, plan, sp, Q) -> float:
    """m, how far the hand or link 7 reaches into the table at the contact knots of ``Q`` (the
    ``table_clearance`` rows there have bound 0 and follow the keyframes: a grasp turned flat over a low
    block puts the palm into the table)."""
    from tbbf_planner.transfer.constraints import TableClearance, evaluate_numeric

    fam = TableClearance(plan, sp, problem.limits.clearance)
    g, rows = evaluate_numeric(fam, Q, sp)
    S = fam.hand.size
    it = np.asarray(rows.item, int)
    sel = ~plan.hand_vs_table[rows.knot] & (it < S) & fam.hand[np.minimum(it, S - 1)]
    return float(np.maximum(rows.lb[sel] - g[sel], 0.0).max(initial=0.0))


def roll_grasps(problem, kin, sp, plan, Q0, ok, score: float, blocked: float):
    """Where the layout blocks the hand at the demonstrated grasps whichever way round the objects are
    taken (``blocked`` m, :func:`_warm_start_score`): the grasps turned about the fingers' closing axis.

    A parallel-jaw grasp holds its object between the same two faces whatever its turn about the axis
    joining the fingers, and retargeting keeps the object's own motion
    (:func:`~tbbf_planner.transfer.retarget.rolled_grasps`): a hand leaning over a block's edge can lean
    less, or more, away from the box beside it. Each grasped object in the order of use, its turns
    :data:`GRASP_ROLLS` at each of its discrete symmetry turns, is scored like a symmetry turn; the first
    object's best is kept before the next is tried, and the search stops once nothing blocks. A candidate
    must leave the hand clear of the other objects and out of the table at its contact knots
    (:func:`_hand_table_shortfall`); the best by (blocked, warm-start score) wins over ``plan`` only if it
    is better. Returns ``(plan, Q0, ok)``."""
    from tbbf_planner.therbligs import Therblig
    from tbbf_planner.transfer.retarget import build_plan, yaw_symmetry

    lim, margin = problem.panda_limits(), problem.limits.joint_margin
    specs = {o.name: o.spec for o in problem.scene.objects}
    grasped: list[str] = []
    for s in problem.segments:
        if s.therblig is Therblig.GRASP and s.obj in problem.X_WO_new and s.obj not in grasped:
            grasped.append(s.obj)
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}
    rolls: dict[str, float] = {}
    best = (blocked > HAND_BLOCK_TOL, score, plan, Q0, ok, blocked)
    for name in grasped:
        sym = yaw_symmetry(specs[name]) if name in specs else 0.0
        alts = [turns.get(name, 0.0)]
        if sym > 0.0 and abs(sym - math.pi) < 1e-9:  # a box: its half turn too
            alts.append(float((alts[0] + 2 * math.pi) % (2 * math.pi) - math.pi))
        choice = None
        for tr in alts:
            for a in GRASP_ROLLS:
                t_, r_ = dict(turns, **{name: tr}), dict(rolls, **{name: a})
                p = build_plan(problem, t_, rolls=r_)
                sc, Q, o, bl = _warm_start_score(p, kin, lim, margin, problem, sp)
                bl = max(bl, _hand_table_shortfall(problem, p, sp, Q))
                key = (bl > HAND_BLOCK_TOL, sc)
                if key < best[:2]:
                    best, choice = (*key, p, Q, o, bl), (t_, r_)
        if choice is not None:
            turns, rolls = choice
        if not best[0]:
            break
    if best[2] is not plan:
        log.info("grasps turned about the fingers' axis %s (symmetry turns %s; warm-start score %.3g, hand %.1f mm "
                 "short of its clearance, was %.3g / %.1f mm)", {k: round(v, 3) for k, v in rolls.items()},
                 {k: round(v, 3) for k, v in turns.items() if v}, best[1], 1e3 * best[5], score, 1e3 * blocked)
    return best[2], best[3], best[4]


def alternative_plans(problem, kin, sp, plan, limit: int = 2, memo: dict | None = None) -> list:
    """Up to ``limit`` other plans than ``plan`` for a retry after a failed solve, best warm start first
    (:func:`_warm_start_score`), each ``(plan, Q0, ok)``: every combination of the turns of the objects
    with a discrete symmetry (a box's half turn) that a Grasp / Use / Release acts on, each among its
    reachable turns whose hand clears the other objects (:func:`turn_check`; the reachable ones where
    none clears); the other objects keep ``plan``'s turns."""
    import itertools

    from tbbf_planner.transfer.retarget import build_plan, yaw_symmetry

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
        if all(_same_turn(a, base.get(k, 0.0)) for k, a in zip(names, combo)):
            continue
        p = build_plan(problem, dict(base, **dict(zip(names, combo))), rolls=plan.grasp_roll)
        sc, Q, o, _ = _warm_start_score(p, kin, lim, problem.limits.joint_margin, problem, sp)
        scored.append((sc, len(scored), p, Q, o))
    scored.sort(key=lambda x: x[:2])
    return [(p, Q, o) for _, _, p, Q, o in scored[:limit]]


_OUTCOME = {"solved": TransferStatus.SOLVED, "infeasible": TransferStatus.INFEASIBLE,
            "iteration_limit": TransferStatus.ITERATION_LIMIT, "numerical_failure": TransferStatus.NUMERICAL_FAILURE}


def _joint_path(problem, plan, Q, backend: str):
    from tbbf_planner.trajectory import GripperEvent, JointPath

    return JointPath(q=np.asarray(Q, float), t_demo=plan.t.copy(), segment=plan.seg.astype(np.int64),
                     segments=plan.knot_segments, wrench_W=plan.wrench_W.copy(),
                     events=tuple(GripperEvent(k, a, o) for k, a, o in plan.events),
                     meta={"backend": backend, "demo_frames": plan.frames.tolist(),
                           "problem": problem.source}).validate()


#: Families whose rows a back-end receives only where they are near their bound at the warm start
#: (active set); rows found violated after a solve are added and the solve repeated. The report always
#: evaluates every row. Values: how near, in the family's unit (a fraction of the limit for "rel").
#: The linear joint-speed rows are pruned only for the Drake back-end (one LinearConstraint per row is
#: costly there); IPOPT gets every one — they are cheap for it, and pruning them made the active-set rounds
#: chase rows violated far from the warm start into the iteration limit (foam-block flips).
PRUNE = {"torque": ("rel", 0.6),
         "table_clearance": ("abs", 0.10), "singularity": ("abs", 0.02)}
PRUNE_DRAKE = dict(PRUNE, joint_velocity=("rel", 0.5), joint_acceleration=("rel", 0.5))
#: m, beyond the clearance: the sphere-object pairs of the object-clearance family given to the solver are
#: those this close at the warm start (the rest join the active set where a solve comes near them). 0.12
#: gave IPOPT a third more rows and, on the ten 60-s benchmark problems, 19-64 iterations against 19-29
#: with 0.06 (the CPU time of the set 6.8 s -> 4.3 s)
OBJECT_MARGIN = 0.06


def _initial_masks(families, Q0, sp, prune=None) -> dict:
    """Row masks (family name -> bool array over its full rows) of the rows near their bounds at ``Q0``."""
    from tbbf_planner.transfer.constraints import ObjectClearance, evaluate_numeric

    prune = PRUNE if prune is None else prune
    masks = {}
    for f in families:
        if isinstance(f, ObjectClearance):
            f.active = None
            g, _ = evaluate_numeric(f, Q0, sp)
            f.active = g < f.clearance + OBJECT_MARGIN  # knot-sphere-object pairs: keeps the graph small
            continue
        if f.name not in prune:
            continue
        kind, near = prune[f.name]
        g, rows = evaluate_numeric(f, Q0, sp)
        _, margin = f.measure(g, rows.lb, rows.ub)
        if kind == "rel":
            span = np.minimum(rows.ub - rows.lb, 1e19)
            masks[f.name] = margin < (1.0 - near) * 0.5 * span
        else:
            masks[f.name] = margin < near
    return masks


def _unprune(families) -> None:
    for f in families:
        if hasattr(f, "active"):
            f.active = None


def _run(problem, plan, families, sp, Q0, backend_name: str, options: dict):
    from tbbf_planner.transfer.backends import get_backend
    from tbbf_planner.transfer.constraints import ObjectClearance, evaluate_numeric
    from tbbf_planner.transfer.report import build_report

    be = get_backend(backend_name)
    prune = PRUNE_DRAKE if backend_name == "drake" else PRUNE
    masks = _initial_masks(families, Q0, sp, prune)
    obj_active = {f.name: f.active.copy() for f in families if isinstance(f, ObjectClearance)}
    Q_start = Q0
    for round_ in range(4):
        for f in families:
            if isinstance(f, ObjectClearance):
                f.active = obj_active[f.name]
        res = be.solve(families, sp, plan, Q_start, options, masks)
        _unprune(families)
        report = build_report(problem, plan, families, sp, res.Q, res.expressed, backend_name)
        grow = False
        for f in families:
            if f.name not in masks and f.name not in obj_active:
                continue
            g, rows = evaluate_numeric(f, res.Q, sp)
            viol, margin = f.measure(g, rows.lb, rows.ub)
            # rows violated, or within 10 % (relative families) / 5 mm of their bound, join the active set
            if prune.get(f.name, ("abs",))[0] == "rel":
                bad = margin < 0.1 * 0.5 * np.minimum(rows.ub - rows.lb, 1e19)
            else:
                bad = margin < 0.005
            cur = masks.get(f.name, obj_active.get(f.name))
            if (bad & ~cur).any():
                grow = True
                log.info("active set: %d violated rows of %s added", int((bad & ~cur).sum()), f.name)
                if f.name in masks:
                    masks[f.name] = cur | bad
                else:
                    obj_active[f.name] = cur | bad
        if not grow or res.outcome != "solved":
            break
        Q_start = res.Q
        log.info("active-set round %d: rows added", round_ + 1)
    return res, report


def solve(problem, *, backend: str | None = None, diagnose: bool = True, retries: int = 2,
          **options) -> TransferResult:
    """Transfer the demonstration of ``problem`` to its new object poses.

    Args:
        problem: a :class:`TransferProblem` or the path of a problem YAML file.
        backend: ``"casadi"`` or ``"drake"`` (default: the problem's).
        diagnose: on failure, relax the violated families one at a time to name those that block.
        retries: after a failed solve (with ``retries > 0``, first continued once from its last iterate if
            IPOPT ran out of iterations), how many other symmetric grasps to solve with in turn
            (:func:`alternative_plans`), then (with ``retries > 0``) the grasps turned about the
            fingers' axis (:func:`roll_grasps`) where that gives a better warm start; the first that
            solves is the result, else the first attempt's failure is.
        options: back-end options overriding the problem's (``max_iter``, ``tol``, ...).
    """
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.problem import TransferProblem, load_problem
    from tbbf_planner.transfer.retarget import build_plan
    from tbbf_planner.transfer.constraints import build_families

    t0 = time.perf_counter()
    try:
        if isinstance(problem, (str, Path)):
            problem = load_problem(problem)
        if not isinstance(problem, TransferProblem):
            raise ValidationError(f"got {type(problem).__name__}", field="problem",
                                  expected="a TransferProblem or a problem file path")
        name = backend or problem.backend.name
        if name not in ("casadi", "drake"):
            raise ValidationError(f"got {name!r}", field="backend", expected="'casadi' or 'drake'")
        opts = dict(problem.backend.options, **options)
        plan = build_plan(problem)
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    sp = symbolic_panda()
    t_plan = time.perf_counter() - t0
    t1 = time.perf_counter()
    plan, Q0, ik_ok = choose_symmetry(problem, sp.kin, plan, sp)
    t_ws = time.perf_counter() - t1

    def attempt(plan, Q0, ik_ok):
        n0 = plan.n
        families = build_families(problem, plan, sp)
        res, report = _run(problem, plan, families, sp, Q0, name, opts)
        frames0 = plan.frames
        plan, families, res, report, Q0, gap = _refine_knots(problem, plan, families, sp, res, report, Q0, name, opts)
        if plan.n != frames0.size:  # refined: the added knots are Transport knots, not IK keyframes
            ok_r = np.ones(plan.n, bool)
            ok_r[np.searchsorted(plan.frames, frames0)] = ik_ok
            ik_ok = ok_r
        return plan, families, res, report, Q0, gap, ik_ok, n0

    attempts, blocked, memo = 1, [], {}
    try:
        out = attempt(plan, Q0, ik_ok)
        if not out[3].satisfied and any(plan.obstacles):
            blocked = blocked_objects(problem, sp.kin, sp, memo, plan.grasp_roll)
        if not out[3].satisfied and retries > 0 and not blocked and out[2].outcome == "iteration_limit":
            # IPOPT ran out of iterations: continued once from its last iterate (a fresh barrier from a
            # point near feasibility: foam flipping com layout 13, 300 iterations, then solved in 91)
            attempts += 1
            again = attempt(out[0], out[2].Q, out[6])
            if again[3].satisfied:
                log.info("solved from the last iterate of the first attempt (attempt %d)", attempts)
                out = (*again[:7], out[7])  # knots refined since the first plan: counted from it
        if not out[3].satisfied and retries > 0 and not blocked:
            # another grasp: the next-best symmetry turns of the objects acted on, each solved in turn
            # (none can help where the layout blocks an object whichever way round)
            for alt in alternative_plans(problem, sp.kin, sp, plan, limit=retries, memo=memo):
                attempts += 1
                again = attempt(*alt)
                if again[3].satisfied:
                    log.info("solved with symmetry turns %s (attempt %d)", alt[0].symmetry_turn, attempts)
                    out = again
                    break
        if not out[3].satisfied and retries > 0 and not blocked and not plan.grasp_roll:
            # then the grasps turned about the fingers' axis, where that gives a better warm start
            sc, _, _, short = _warm_start_score(plan, sp.kin, problem.panda_limits(), problem.limits.joint_margin,
                                                problem, sp)
            alt = roll_grasps(problem, sp.kin, sp, plan, Q0, ik_ok, sc, short)
            if alt[0] is not plan:
                attempts += 1
                again = attempt(*alt)
                if again[3].satisfied:
                    log.info("solved with the grasps turned %s (attempt %d)", alt[0].grasp_roll, attempts)
                    out = again
        plan, families, res, report, Q0, gap, ik_ok, n_knots0 = out
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a solver crash becomes a status, never a traceback
        log.exception("back-end %s failed", name)
        return TransferResult(TransferStatus.NUMERICAL_FAILURE, message=f"{name} back-end failed: {exc}")
    if report.satisfied:
        status = TransferStatus.SOLVED
    else:
        status = _OUTCOME[res.outcome]
        if status is TransferStatus.SOLVED:
            status = TransferStatus.NUMERICAL_FAILURE
    stats = {"backend": name, "raw_status": res.raw_status, "iterations": res.iterations,
             "solve_time_s": res.solve_time, "build_time_s": res.build_time, "warm_start_time_s": t_ws,
             "plan_time_s": t_plan, "knots": plan.n, "keyframes": int(plan.keyframes.size),
             "demo_duration_s": float(problem.demo.duration), "warm_start_ik_failures": int((~ik_ok).sum()),
             "cost": res.cost, "symmetry_turns": {k: float(v) for k, v in plan.symmetry_turn.items()},
             "grasp_rolls": {k: float(v) for k, v in plan.grasp_roll.items()},
             "refined_knots": int(plan.n - n_knots0), "interval_clearance_min_m": gap, "attempts": attempts}
    blocking: dict[str, list] = {}
    message = f"{status.value}: {name} ({res.raw_status}) in {res.solve_time:.2f} s, {plan.n} knots"
    if status is not TransferStatus.SOLVED:
        blocking = {"segments": report.violated_segments(), "families": report.violated_families()}
        blocking["unreachable_keyframes"] = _unreachable_keyframes(plan, sp.kin, ik_ok)
        if diagnose:
            blocking["families_blocking"], blocking["families_conflicting"] = _diagnose(
                problem, plan, families, sp, Q0, name, opts, report)
        unr = blocking["unreachable_keyframes"]
        blocking["blocked_objects"] = blocked
        for b in blocking["blocked_objects"]:
            message += (f"; the hand at the keyframes of {b['object']} is {-1e3 * b['hand_margin_m']:.1f} mm short "
                        f"of its clearance from {b['against']} whichever way round it is taken, its grasp turned "
                        f"about the fingers' axis by up to {max(GRASP_ROLLS):.2f} rad or not (the layout blocks the "
                        "task as demonstrated)")
        if unr:
            message += "; unreachable keyframes (IK) in segment(s) " + ", ".join(
                sorted({f"{u['segment']} {u['therblig']}({u['object']})" for u in unr}))
        if blocking.get("families_blocking"):
            message += "; relaxing " + ", ".join(blocking["families_blocking"]) + " alone makes it feasible"
        if blocking.get("families_conflicting"):
            message += ("; satisfied at the last iterate but in conflict with it (dropping one alone makes "
                        "the problem feasible): " + ", ".join(blocking["families_conflicting"]))
        segs = ", ".join(f"{s['index']} {s['therblig']}({s['object'] or '-'})" for s in blocking["segments"])
        message += f"; violated at the last iterate in segment(s) {segs}: {', '.join(blocking['families'])}"
    stats["total_time_s"] = time.perf_counter() - t0
    path = _joint_path(problem, plan, res.Q, name)
    import functools

    from tbbf_planner.transfer.report import build_report

    evaluate = functools.partial(_evaluate_at, build_report, problem, plan, families, sp, res.expressed, name)
    from tbbf_planner.transfer.constraints import sample_clearance

    clearance_at = functools.partial(sample_clearance, plan, sp, clearance=problem.limits.clearance)
    return TransferResult(status, path, report, stats, message, blocking, evaluate, clearance_at)


#: rounds of knot refinement after a solve (each adds the midpoint frame of every Transport interval whose
#: path comes closer to an object than half the clearance between its knots)
REFINE_ROUNDS = 6


def _refine_knots(problem, plan, families, sp, res, report, Q0, name, opts):
    """Make knots where the solved path cuts an object BETWEEN two knots, and solve again.

    The clearance families bound the distance at the knots; between two Transport knots (the joint path
    is interpolated there) the arm or the held object can pass through an object the knots clear — in a
    new layout a transport's knots lie up to ~20 cm of hand travel apart. After a solve whose report is
    satisfied, :func:`~tbbf_planner.transfer.constraints.interval_clearance` samples each interval (densely
    enough that no sphere moves more than the clearance between two samples); where
    the distance falls below half the clearance, the demonstration frame midway between the two knots
    becomes a knot tied to their chord (the ``refined_knot`` family: a free knot there would only let the
    path jump past the object next to it), the plan is rebuilt with the same symmetry turns, and the
    solver restarts from the solution interpolated onto the new knots. The refined problem's result is kept whatever it is (a
    path through an object is not a solution: the report's ``between_knot_clearance`` entries
    (:func:`~tbbf_planner.transfer.report.with_between_knot_clearance`) fail where a chord still enters an
    object or the table). Returns ``(plan, families, res, report, Q0, gap)`` with
    ``gap`` the smallest between-knot clearance of the final path (m; ``None`` if none was checked)."""
    from tbbf_planner.transfer.constraints import build_families, interval_clearance
    from tbbf_planner.transfer.report import with_between_knot_clearance
    from tbbf_planner.transfer.retarget import build_plan

    clearance = problem.limits.clearance
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}
    # knots a previous refinement added stay (a solve continued from a refined plan's last iterate)
    triplets: list[tuple[int, int, int]] = [tuple(int(plan.frames[k]) for k in t) for t in plan.ties]
    gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    for round_ in range(REFINE_ROUNDS):
        if not report.satisfied:
            break
        bad = np.flatnonzero(gaps < 0.5 * clearance)
        f = plan.frames
        new = [(int(f[k]), int(f[k] + f[k + 1]) // 2, int(f[k + 1])) for k in bad if f[k + 1] - f[k] >= 2]
        if not new:
            break
        log.info("knot refinement %d: %d interval(s) closer than %.3f m to an object (worst %.3f m); %d knot(s) added",
                 round_ + 1, bad.size, 0.5 * clearance, float(gaps.min()), len(new))
        triplets += new
        plan_r = build_plan(problem, turns, triplets, rolls=plan.grasp_roll)
        Q0 = np.stack([np.interp(plan_r.frames, plan.frames, res.Q[:, j]) for j in range(7)], axis=1)
        families = build_families(problem, plan_r, sp)
        plan = plan_r
        res, report = _run(problem, plan, families, sp, Q0, name, opts)
        gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    finite = gaps[np.isfinite(gaps)]
    if finite.size and finite.min() < 0.5 * clearance:
        log.info("knot refinement: the path still comes %.3f m close to an object between two knots", finite.min())
    report = with_between_knot_clearance(report, plan, gaps)
    return plan, families, res, report, Q0, (float(finite.min()) if finite.size else None)


def _evaluate_at(build_report, problem, plan, families, sp, expressed, backend, Q):
    Q = np.asarray(Q, dtype=float)
    if Q.shape != (plan.n, 7):
        raise ValidationError(f"Q has shape {Q.shape}", field="Q", expected=f"({plan.n}, 7), one row per knot")
    return build_report(problem, plan, families, sp, Q, expressed, backend)


#: Families relaxed together by the diagnosis (a pose that cannot be reached violates all four).
GROUPS = {"pose": ("keyframe_position", "keyframe_orientation", "path_position", "path_orientation"),
          "joint_timing": ("joint_velocity", "joint_acceleration"), "hold_still": ("hold_still",),
          "refined_knot": ("refined_knot",),
          "singularity": ("singularity",), "torque": ("torque",), "table_clearance": ("table_clearance",),
          "object_clearance": ("object_clearance",), "joint_position": ("joint_position",),
          "retreat": ("retreat",)}


def _diagnose(problem, plan, families, sp, Q0, name, opts, report) -> tuple[list[str], list[str]]:
    """Which families keep the problem infeasible, as two lists:

    - blocking: violated families (or groups of them, see :data:`GROUPS`) whose removal alone makes the
      rest satisfiable;
    - conflicting: families the last iterate satisfies, but whose removal alone (every violated family
      kept) makes the problem satisfiable — what a violated keyframe is up against (the table under a
      stretched arm's wrist, the singularity margin at the edge of the workspace, ...); empty when
      dropping any one of them solves (then the solve itself, not a conflict, failed).

    Each trial is a short solve (at most 150 iterations, 5 s)."""
    blocking, conflicting = [], []
    opts = dict(opts, max_iter=min(int(opts.get("max_iter", 300)), 150),
                max_cpu_time=min(float(opts.get("max_cpu_time", 20.0)), 5.0))
    from tbbf_planner.transfer.report import BETWEEN_KNOTS

    # the between-knot clearance is no family of the NLP (knot refinement enforces it): nothing to relax
    violated = set(report.violated_families()) - {BETWEEN_KNOTS}
    if not violated:
        log.info("diagnosis: only the between-knot clearance fails (the path cuts an object between knots)")
        return blocking, conflicting
    present = {f.name for f in families}

    def satisfiable_without(members) -> bool:
        rest = [f for f in families if f.name not in members]
        try:
            _, rep = _run(problem, plan, rest, sp, Q0, name, opts)
        except Exception:  # noqa: BLE001 - a failed trial says nothing
            return False
        return bool(rep.satisfied)

    for group, members in GROUPS.items():
        if violated & set(members) and satisfiable_without(members):
            blocking.extend(m for m in members if m in violated)
    tested = hits = 0
    for group, members in GROUPS.items():
        if group == "pose" or violated & set(members) or not present & set(members):
            continue
        tested += 1
        if satisfiable_without(members):
            hits += 1
            conflicting.extend(m for m in members if m in present)
    if tested > 1 and hits == tested:
        # every single relaxation solves: the solver's path, not one family, is what failed
        log.info("diagnosis: each satisfied family dropped alone makes it solvable: no conflict singled out")
        conflicting = []
    log.info("diagnosis: blocking families %s, conflicting %s", blocking, conflicting)
    return blocking, conflicting


def _unreachable_keyframes(plan, kin, ik_ok) -> list[dict]:
    """Keyframes that inverse kinematics cannot reach even with restarts (cheap, decisive evidence)."""
    out = []
    for k in plan.keyframes:
        if ik_ok[k]:
            continue
        r = kin.ik(plan.X_ref[k], kin.q_nominal, restarts=8)
        if not r.ok:
            s = plan.segments[plan.seg[k]]
            out.append({"segment": int(plan.seg[k]), "therblig": s.therblig.code, "object": s.obj, "knot": int(k),
                        "frame": int(plan.frames[k]), "position_error_m": float(r.position_error)})
    return out
