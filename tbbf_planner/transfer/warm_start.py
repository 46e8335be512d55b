"""The warm start of a transfer: inverse kinematics of the retargeted reference poses along the knots
(tracked, or chosen among several IK branches per knot), and how hard a plan's warm start looks
(:func:`warm_start_score`), by which the grasp search ranks plans."""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.therbligs import Segment
from tbbf_planner.transfer.clearance import ObjectClearance
from tbbf_planner.transfer.family import Rows, evaluate_numeric
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import CONTACT, Plan

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics, PandaLimits
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["IKMemo", "SINGULAR_COST", "contact_chains", "object_clearance_rows", "reach_knots", "singular_knots",
           "track_segment", "warm_start", "warm_start_score"]

log = logging.getLogger(__name__)


class IKMemo:
    """A :class:`~tbbf_planner.robot.PandaKinematics` whose :meth:`ik` answers a call it has seen before
    (the same target pose, start and options, bit for bit) from memory; every other attribute is the
    wrapped model's.

    :meth:`PandaKinematics.ik` is a function of its arguments alone (its random restarts come from a
    generator seeded with 0 unless one is passed), so a remembered answer is the answer. The grasp search
    scores many plans that differ only in the knots acting on one object (a symmetry turn, a grasp turned
    about the fingers' axis): the branch warm starts of the other knots repeat the same IK calls, about
    two in three on a foam-block flip. One memo serves one :func:`~tbbf_planner.transfer.solve.solve`;
    it keeps at most :attr:`MAX_ENTRIES` answers (then it stops adding). Calls with a generator as
    ``rng`` (its state would change the answer) are not remembered."""

    MAX_ENTRIES = 200_000

    def __init__(self, kin: PandaKinematics) -> None:
        self.kin = kin
        self._memo: dict[tuple, Any] = {}
        self.hits = 0
        self.misses = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.kin, name)

    def ik(self, X_WE_target, q_init=None, **kw):
        """:meth:`PandaKinematics.ik`, remembered (each answer's ``q`` a fresh copy)."""
        if isinstance(kw.get("rng"), np.random.Generator):
            return self.kin.ik(X_WE_target, q_init, **kw)
        q0 = None if q_init is None else np.ascontiguousarray(q_init, dtype=float).tobytes()
        key = (np.ascontiguousarray(X_WE_target, dtype=float).tobytes(), q0, tuple(sorted(kw.items())))
        r = self._memo.get(key)
        if r is None:
            self.misses += 1
            r = self.kin.ik(X_WE_target, q_init, **kw)
            if len(self._memo) < self.MAX_ENTRIES:
                self._memo[key] = r
        else:
            self.hits += 1
        return dataclasses.replace(r, q=r.q.copy())


def singular_knots(plan: Plan, kin: PandaKinematics, Q: np.ndarray, w_min: float) -> np.ndarray:
    """``(N,)`` bool: the pose-constrained knots (keyframes and contact path knots, where the solver cannot
    move the hand) at which ``Q`` is below the manipulability floor ``w_min`` (all False for ``w_min <= 0``).

    There the hand's pose and the floor conflict on the IK branch of ``Q``: on a branch whose self-motion
    cannot raise the manipulability to the floor (an elbow folded against its limit beside the base, say)
    the solver can only trade the pose for it, and IPOPT wanders at its iteration limit; another branch
    may reach the same poses well clear of the floor."""
    out = np.zeros(plan.n, bool)
    if w_min <= 0.0:
        return out
    fixed = np.ones(plan.n, bool)
    fixed[np.asarray(plan.free, int)] = False
    for k in np.flatnonzero(fixed):
        out[k] = kin.manipulability(Q[k]) < w_min
    return out


def warm_start(plan: Plan, kin: PandaKinematics, lim: PandaLimits | None = None,
               margin: float = 0.0, w_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """IK of the retargeted reference poses along the knots, starting from the demonstration's first
    configuration: ``(Q0 (N, 7), ok (N,))``.

    First :meth:`PandaKinematics.ik_track` (continuous, no restarts). Where it loses the path — a
    retargeted segment whose hand turns further than the demonstration's posture allows, so the tracked
    branch runs into a joint limit although another branch reaches every knot — or, with a manipulability
    floor ``w_min``, where it reaches a pose-constrained knot only below that floor
    (:func:`singular_knots`), :func:`_branch_warm_start` chooses, knot by knot, among several IK branches
    the sequence with the smallest joint jumps (and, with ``w_min``, the fewest knots below the floor). A
    tracked knot closer than ``margin`` rad to a joint limit counts as lost (the solver's bounds would
    clip it off its pose). ``ok`` says whether each knot was reached (a knot below the floor is reached)."""
    r = kin.ik_track(plan.X_ref, plan.q_demo[0], max_joint_step=1.0, stop_on_failure=True)
    Q, ok = np.asarray(r.q), np.asarray(r.ok)
    if margin > 0.0:
        lo, hi = np.asarray(kin.lower) + margin - 1e-6, np.asarray(kin.upper) - margin + 1e-6
        ok = ok & ((Q >= lo) & (Q <= hi)).all(axis=1)
    if ok.all() and not singular_knots(plan, kin, Q, w_min).any():
        return Q, ok
    return _branch_warm_start(plan, kin, Q, ok, lim, margin, w_min)


#: candidate IK branches kept per knot by :func:`_branch_warm_start`
N_BRANCHES = 4


def _branch_warm_start(plan, kin, Q_track, ok_track, lim=None, margin: float = 0.0, w_min: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Multi-branch warm start: per knot a few IK solutions (the tracked one, one seeded by the
    demonstration's posture at that knot, ones propagated forward and backward from the neighbours'
    candidates, random restarts where none converged), then dynamic programming over knots for the
    sequence with the least joint motion, joint-speed excess (at the demonstration's timing) and joint
    limit proximity, and (``w_min > 0``) the fewest pose-constrained knots below the manipulability floor.
    A contact chain the chosen sequence does not follow, or follows below the floor, is tracked whole
    from other postures (:func:`track_segment`, its paths kept clear of the floor). Returns ``(Q (N, 7),
    ok (N,))``."""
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
    w = _candidate_manipulability(kin, cands, free, w_min)
    Q, ok = _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max, w, w_min)
    # a contact chain the chosen sequence does not follow (a knot unreached or a branch switch inside
    # it), or follows below the manipulability floor: knot-by-knot IK may have lost a path that tracking
    # the whole chain from other starting postures follows (another wrist branch, say); its joint path
    # joins the candidates, and so do the knots after and before it continued on that branch, then the
    # sequence is chosen again
    tracked = 0
    sing = singular_knots(plan, kin, Q, w_min)
    for seg in contact_chains(plan):
        if ok[seg.start:seg.stop].all() and not sing[seg.start:seg.stop].any():
            continue
        for path in track_segment(plan, kin, seg, margin=max(margin, 1e-4), dq_max=dq_max, max_paths=2,
                                  w_min=w_min):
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
        w = _candidate_manipulability(kin, cands, free, w_min)
        Q, ok = _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max, w, w_min)
    log.info("branch warm start: %d of %d knots ok, %d below the manipulability floor, %d segment paths tracked "
             "(knot-by-knot tracking: %d)", int(ok.sum()), n, int(singular_knots(plan, kin, Q, w_min).sum()),
             tracked, int(ok_track.sum()))
    return Q, ok


#: the branch choice's cost of a pose-constrained knot's candidate below the manipulability floor (that of
#: an unreached knot is 100: a knot reached below the floor is better than one not reached)
SINGULAR_COST = 30.0


def _candidate_manipulability(kin, cands, free, w_min: float) -> list[np.ndarray] | None:
    """Per knot, the manipulability of each IK candidate at a pose-constrained knot (``inf`` at a free
    knot); ``None`` without a floor (``w_min <= 0``)."""
    if w_min <= 0.0:
        return None
    return [np.array([np.inf if free[k] else kin.manipulability(q) for q in c]) for k, c in enumerate(cands)]


def _branch_choice(plan, cands, free, Q_track, lo, hi, dq_max, w=None, w_min: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Dynamic programming over the knots' IK candidates ``cands`` (a list per knot) for the sequence
    with the least joint motion, joint-speed excess at the demonstration's timing and joint-limit
    proximity, and (with the candidates' manipulability ``w``, :func:`_candidate_manipulability`) the
    fewest candidates below the floor ``w_min`` (:data:`SINGULAR_COST` each): ``(Q (N, 7), ok (N,))``, ok
    where a knot was reached without a jump over 1 rad."""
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
        low = SINGULAR_COST * (w[use[i]] < w_min) if w is not None and reached[use[i]] else 0.0
        return 10.0 * inside + (0.0 if reached[use[i]] else 100.0) + low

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


def warm_start_score(plan: Plan, kin: PandaKinematics, lim: PandaLimits, margin: float,
                     problem: TransferProblem | None = None, sp: SymbolicPanda | None = None
                     ) -> tuple[float, np.ndarray, np.ndarray, float]:
    """How hard a plan's warm start looks: ``(score, Q0, ok, blocked)``; lower is better. Inverse-kinematics
    failures dominate, then postures inside the joint margin, then (with ``problem`` and ``sp``) how deep
    the arm's spheres reach into the other objects (``100`` per metre summed over the sphere-object pairs:
    a grasp from the side of a box that leaves the wrist in a can), then (with ``problem``) the reached
    keyframes and contact path knots below the manipulability floor (:data:`SINGULAR_COST` each: no IK
    branch clear of the floor was found there, :func:`singular_knots`), then joint speeds over the datasheet
    limits at the demonstration's timing, then how far the hands turn from the demonstration (a tie-break).
    ``blocked`` (m) is the largest clearance shortfall of the hand (and link 7) at a Grasp / Use / Release
    knot: there the hand follows the object-relative keyframes, so no solver can move it out."""
    w_min = problem.limits.manipulability_min if problem is not None else 0.0
    Q, ok = warm_start(plan, kin, lim, margin, w_min)
    lo, hi = np.asarray(lim.q_min) + margin, np.asarray(lim.q_max) - margin
    inside = np.maximum(np.maximum(lo - Q, Q - hi), 0.0).sum()
    v = np.abs(np.diff(Q, axis=0)) / np.diff(plan.t)[:, None] / np.asarray(lim.dq_max)
    over = np.maximum(v - 1.0, 0.0).sum()
    turn = sum(abs(a) for a in plan.symmetry_turn.values())
    clash, blocked = _clearance_shortfall(problem, plan, sp, Q) if problem is not None and sp is not None \
        else (0.0, 0.0)
    low = float((singular_knots(plan, kin, Q, w_min) & ok).sum())
    score = (100.0 * float((~ok).sum()) + 10.0 * float(inside) + 100.0 * clash + SINGULAR_COST * low + float(over)
             + 1e-3 * turn)
    return score, Q, ok, blocked


def _clearance_shortfall(problem: TransferProblem, plan: Plan, sp: SymbolicPanda, Q: np.ndarray
                         ) -> tuple[float, float]:
    """``(total, fixed)`` m: the object-clearance shortfall of ``Q`` summed over its sphere-object pairs,
    and the largest among the spheres the contact keyframes fix (:meth:`ObjectClearance.keyframe_fixed`)."""
    fam, g, rows = object_clearance_rows(problem, plan, sp, Q)
    if fam is None:
        return 0.0, 0.0
    short = np.maximum(rows.lb - g, 0.0)
    return float(short.sum()), float(short[fam.keyframe_fixed(rows)].max(initial=0.0))


def object_clearance_rows(problem: TransferProblem, plan: Plan, sp: SymbolicPanda, Q: np.ndarray
                          ) -> tuple[ObjectClearance | None, np.ndarray | None, Rows | None]:
    """``(family, g, rows)``: the numeric :class:`ObjectClearance` rows of ``Q`` (``None`` thrice without
    obstacles)."""
    if not any(plan.obstacles):
        return None, None, None
    fam = ObjectClearance(plan, sp, problem.limits.clearance)
    return (fam, *evaluate_numeric(fam, Q, sp))


def contact_chains(plan: Plan, obj: str | None = None) -> list[Segment]:
    """Runs of Grasp / Use / Release segments (in knots) that follow one another with no free knot
    between them (a flip's Use and the Release after it), each as one :class:`Segment` spanning the run
    (therblig and object of its first segment): the arm cannot change its IK branch inside a run. With
    ``obj``, only the runs with a segment acting on ``obj``."""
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


def track_segment(plan: Plan, kin: PandaKinematics, seg: Segment, *, margin: float = 1e-4,
                  dq_max: np.ndarray | None = None, seeds: int = 8, q_start: np.ndarray | None = None,
                  max_paths: int = 1, w_min: float = 0.0) -> list[np.ndarray]:
    """Joint paths ``(stop - start, 7)`` along which inverse kinematics follows a contact segment's
    retargeted poses (keyframes and path) continuously: every knot reached with the joints ``margin`` rad
    inside their limits (and, ``w_min > 0``, the manipulability at or above ``w_min``), and joint steps
    between knots within ``dq_max`` at the demonstration's timing.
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
        if w_min > 0.0 and kin.manipulability(r.q) < w_min:
            continue
        path, good = [r.q], True
        for k in ks[1:]:
            r = kin.ik(plan.X_ref[k], path[-1], restarts=0, max_iters=60, margin=margin)
            step = np.abs(r.q - path[-1]) / max(float(plan.t[k] - plan.t[k - 1]), 1e-3)
            if not r.ok or (step > dq_max).any() or (w_min > 0.0 and kin.manipulability(r.q) < w_min):
                good = False
                break
            path.append(r.q)
        if good:
            paths.append(np.array(path))
            if len(paths) >= max_paths:
                break
    return paths


def reach_knots(plan: Plan, kin: PandaKinematics, seg: Segment, *, margin: float = 1e-4,
                restarts: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Inverse kinematics of a contact segment's retargeted poses knot by knot, each knot on its own (no
    continuity or joint-speed condition between knots, unlike :func:`track_segment`): ``(Q (stop - start,
    7), ok (stop - start,))``. A knot is tried from the previous knot's posture where that was reached,
    then from the demonstration's posture there, then (a keyframe of ``plan`` only) from the nominal
    posture with ``restarts`` seeded random restarts; ``ok`` where it is reached with the joints
    ``margin`` rad inside their limits. An unreached knot's row is the demonstration's posture."""
    ks = np.arange(seg.start, seg.stop)
    key = set(int(k) for k in plan.keyframes)
    Q = np.array(plan.q_demo[seg.start:seg.stop], float)
    ok = np.zeros(ks.size, bool)
    for i, k in enumerate(ks):
        seeds = ([Q[i - 1]] if i > 0 and ok[i - 1] else []) + [plan.q_demo[k]]
        for q0 in seeds:
            r = kin.ik(plan.X_ref[k], q0, restarts=0, max_iters=60, margin=margin)
            if r.ok:
                break
        if not r.ok and int(k) in key and restarts > 0:
            r = kin.ik(plan.X_ref[k], kin.q_nominal, restarts=restarts, margin=margin)
        if r.ok:
            Q[i], ok[i] = r.q, True
    return Q, ok
