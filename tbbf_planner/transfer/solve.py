"""``solve(problem) -> TransferResult``: retarget, check what a presolve can prove
(:mod:`~tbbf_planner.transfer.presolve`), choose the symmetric grasps, warm start, optimise, report; on
failure retry (continued, with the clearance relaxed then restored, with the next-best grasps), then
diagnose — all within one budget (:data:`TIME_LIMIT_S`, the back-end options ``time_limit`` and
``time_clock``), by default of deterministic work (:mod:`~tbbf_planner.transfer.budget`): the same problem
gives the same plan and verdict however loaded the machine is.

Config → Solver → Result: a :class:`TransferProblem` goes in; a :class:`TransferResult` with a
:class:`TransferStatus` always comes out (never a traceback for bad input or an infeasible layout).
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.trajectory import GripperEvent, JointPath
from tbbf_planner.transfer.active_set import solve_active_set
from tbbf_planner.transfer.backends import BackendOutcome, BackendResult
from tbbf_planner.transfer.budget import Budget, WorkKin
from tbbf_planner.transfer.constraints import build_families
from tbbf_planner.transfer.diagnose import diagnose_families, unreachable_keyframes
from tbbf_planner.transfer.duals import KeyedDuals
from tbbf_planner.transfer.evaluator import plan_meta
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.grasp_search import (alternative_plans, blocked_objects, choose_symmetry, free_grasps,
                                                roll_grasps)
from tbbf_planner.transfer.kinematics import SymbolicPanda, symbolic_panda
from tbbf_planner.transfer.options import check_options
from tbbf_planner.transfer.presolve import PRESOLVE_TIME_S, Presolve, presolve
from tbbf_planner.transfer.problem import TransferProblem, load_problem
from tbbf_planner.transfer.refine import refine_knots, unrefinable_chord
from tbbf_planner.transfer.regrasp import REGRASP_SOLVES, arm_blocked, culprits, grasp_key, grasp_rank, regrasp_plans
from tbbf_planner.transfer.report import ConstraintReport
from tbbf_planner.transfer.retarget import Plan, build_plan
from tbbf_planner.transfer.target_screen import restricted_turns, target_turns
from tbbf_planner.transfer.warm_start import IKMemo, warm_start_score

__all__ = ["Attempt", "MIN_RETRY_S", "TIME_LIMIT_S", "TransferResult", "TransferStatus", "solve"]

log = logging.getLogger(__name__)

#: s, the default budget of one :func:`solve` (the back-end option ``time_limit``): ws of work (what about as
#: many CPU seconds buy, :mod:`~tbbf_planner.transfer.budget`), or s on the clock ``time_clock``. The
#: slowest feasible problems measured (fresh layouts, a solvable flip of the reach tests) need 10-20 s of
#: CPU on a shared 2-core machine: a 10-s budget turns them into time limits
TIME_LIMIT_S = 30.0
#: s, the least time left for a retry to start (a solve given less rarely gets anywhere)
MIN_RETRY_S = 0.5
#: the share of the budget the attempts may use when a failure is to be diagnosed (the rest is the
#: diagnosis's)
ATTEMPT_SHARE = 0.8
#: the share of the budget by which the grasp search before the first attempt stops scoring candidates
#: (:func:`~tbbf_planner.transfer.grasp_search.choose_symmetry`: a layout that makes it try every turn of
#: every grasp could otherwise spend the whole budget there)
SEARCH_SHARE = 0.3


class TransferStatus(enum.StrEnum):
    """Outcome of a transfer solve."""

    SOLVED = "solved"                        #: every constraint family satisfied (the report says so)
    INFEASIBLE = "infeasible"                #: no feasible path: the presolve proved it, or the solver found none
    ITERATION_LIMIT = "iteration_limit"      #: stopped by the iteration / time limit, constraints violated
    NUMERICAL_FAILURE = "numerical_failure"  #: the solver failed for numerical reasons
    INVALID_INPUT = "invalid_input"          #: the problem did not validate (see ``message``)


#: the transfer's status where the report is not satisfied, by the back-end's outcome (a back-end that
#: says solved while the report is not satisfied failed numerically)
_STATUS = {BackendOutcome.SOLVED: TransferStatus.NUMERICAL_FAILURE,
           BackendOutcome.INFEASIBLE: TransferStatus.INFEASIBLE, BackendOutcome.ITERATION_LIMIT: TransferStatus.ITERATION_LIMIT,
           BackendOutcome.NUMERICAL_FAILURE: TransferStatus.NUMERICAL_FAILURE}


#: the back-ends' raw statuses of a solve stopped by its time limit
_TIME_STATUSES = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


@dataclass(frozen=True, eq=False)
class TransferResult:
    """Result of :func:`solve`.

    Attributes:
        status: :class:`TransferStatus` (always present).
        path: the joint path (None for INVALID_INPUT); for a failed solve, the iterate the solver stopped
            at, for inspection.
        report: the constraint report (None for INVALID_INPUT).
        stats: solver statistics (back-end, raw status, iterations, times in s, knots, rows).
        message: one line saying what happened (and which segments / families block, if any).
        blocking: for a failed solve, ``{"segments": [...], "families": [...], "unreachable_keyframes":
            [...], "blocked_objects": [...]}`` (the objects whose demonstrated grasp the layout's other
            objects block whichever way round, :func:`~tbbf_planner.transfer.grasp_search.blocked_objects`)
            and, with the diagnosis, ``"families_blocking"`` (violated families whose removal alone makes
            it feasible) and ``"families_conflicting"`` (satisfied families whose removal alone does: what
            the violated ones are up against), see
            :func:`~tbbf_planner.transfer.diagnose.diagnose_families`. A problem the presolve found
            infeasible has no path and no report; its ``blocking`` has ``"presolve"``, the findings
            (:class:`~tbbf_planner.transfer.presolve.Finding`, as dicts), and the keys above from them.
    """

    status: TransferStatus
    path: JointPath | None = None
    report: ConstraintReport | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    blocking: dict[str, list] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status is TransferStatus.SOLVED

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status.value, "message": self.message, "stats": self.stats,
                "blocking": self.blocking}


@dataclass(frozen=True, eq=False)
class Attempt:
    """One solve of a plan (active set and knot refinement included).

    Attributes:
        plan: the plan solved (refined: with the knots the refinement added).
        families: its constraint families.
        result: the back-end's last result.
        report: its constraint report.
        Q0: the warm start of the last solve.
        gap: the smallest between-knot clearance of the final path (m; ``None`` if none was checked).
        ik_ok: per knot of ``plan``, whether the warm start's inverse kinematics reached it.
        n_knots0: the knots of the plan before refinement.
    """

    plan: Plan
    families: list[Family]
    result: BackendResult
    report: ConstraintReport
    Q0: np.ndarray
    gap: float | None
    ik_ok: np.ndarray
    n_knots0: int

    @property
    def satisfied(self) -> bool:
        return bool(self.report.satisfied)


@dataclass(frozen=True)
class _Setup:
    """What every attempt of one :func:`solve` shares; ``budget``: the attempts' share of the time budget,
    ``whole``: all of it (the diagnosis's); ``kin``: the kinematics the grasp search's inverse kinematics
    runs on (the solve's :class:`~tbbf_planner.transfer.warm_start.IKMemo`; default ``sp.kin``)."""

    problem: TransferProblem
    sp: SymbolicPanda
    backend: str
    options: dict
    budget: Budget | None = None
    whole: Budget | None = None
    kin: Any = None

    def left(self) -> float:
        """What is left for the attempts (ws of work, or s on the budget's clock)."""
        return float("inf") if self.budget is None else self.budget.left()


def _attempt(su: _Setup, plan: Plan, Q0: np.ndarray, ik_ok: np.ndarray, duals: KeyedDuals | None = None) -> Attempt:
    """Solve ``plan`` from ``Q0`` (and, with the option ``warm_duals``, the multipliers ``duals`` of the
    solve ``Q0`` came from; active set, then knot refinement)."""
    n0 = plan.n
    families = build_families(su.problem, plan, su.sp)
    res, report = solve_active_set(su.problem, plan, families, su.sp, Q0, su.backend, su.options, su.budget, duals)
    frames0 = plan.frames
    r = refine_knots(su.problem, plan, families, su.sp, res, report, Q0, su.backend, su.options, su.budget)
    if r.plan.n != frames0.size:  # refined: the added knots are Transport knots, not IK keyframes
        ok_r = np.ones(r.plan.n, bool)
        ok_r[np.searchsorted(r.plan.frames, frames0)] = ik_ok
        ik_ok = ok_r
    return Attempt(r.plan, r.families, r.result, r.report, r.Q0, r.gap, ik_ok, n0)


#: the clearance's scale in the first stage of the continuation (:func:`_clearance_continuation`)
CONTINUATION_SCALE = 0.5
#: shares of the whole budget by which the plain continuation of an attempt stopped by its iteration limit
#: and the relaxed stage of the clearance continuation stop, so that each leaves the next its time (the
#: first attempt has all of the attempts' share: stopping it earlier loses problems it would solve)
CONTINUE_SHARE, RELAXED_SHARE = 0.6, 0.7


def _share(su: _Setup, share: float) -> _Setup:
    """``su`` with its attempts' budget ending at ``share`` of the whole (never later than it ends)."""
    return su if su.budget is None else dataclasses.replace(su, budget=su.budget.until(share))


def _clearance_continuation(su: _Setup, att: Attempt) -> Attempt:
    """The continuation on the clearance after an iteration limit: the plan solved with the clearance
    scaled by :data:`CONTINUATION_SCALE` from the stopped attempt's last iterate (a wider corridor
    through the clutter, which IPOPT crosses in fewer iterations), then at the full clearance from that
    solution (and its multipliers, with the option ``warm_duals``). The relaxed stage's knots (its refinement's too) are kept; returns the full-clearance
    attempt (or the relaxed one's failure, if that stage did not solve)."""
    lim = su.problem.limits
    relaxed = dataclasses.replace(su, problem=dataclasses.replace(
        su.problem, limits=dataclasses.replace(lim, clearance=CONTINUATION_SCALE * lim.clearance)))
    first = _attempt(_share(relaxed, RELAXED_SHARE), att.plan, att.result.Q, att.ik_ok)
    if not first.satisfied or su.left() <= MIN_RETRY_S:
        log.info("clearance continuation: the relaxed stage did not solve (%s)", first.result.raw_status)
        return att
    return dataclasses.replace(_attempt(su, first.plan, first.result.Q, first.ik_ok, first.result.keyed_duals),
                               n_knots0=att.n_knots0)


def _attempts(su: _Setup, plan: Plan, Q0: np.ndarray, ik_ok: np.ndarray, retries: int
              ) -> tuple[Attempt, int, list[dict], bool]:
    """The first attempt, then (if it fails and ``retries > 0``) the retries in turn, each while at least
    :data:`MIN_RETRY_S` of the budget is left: where the layout blocks the hand at an object under the
    grasps chosen (:func:`~tbbf_planner.transfer.grasp_search.blocked_objects`), the other grasps it allows
    (:func:`~tbbf_planner.transfer.grasp_search.free_grasps`; if one frees it, that attempt is the base of
    the retries; if none frees every blocked object, the retries below stop there); after an iteration
    limit its last iterate continued once, then the continuation on the
    clearance (:func:`_clearance_continuation`); the other grasps of the objects held where the attempt
    failed (:func:`~tbbf_planner.transfer.regrasp.culprits`, at most
    :data:`~tbbf_planner.transfer.regrasp.REGRASP_SOLVES`, best first); the next-best symmetry turns;
    the grasps turned about the fingers' axis (a grasp already solved is not solved again). Where the warm
    start leaves a keyframe or contact path knot unreached (:func:`unreached_contact`), the turned grasps
    are looked at BEFORE the first attempt, which then solves the one with the better warm start (more
    iterations on a plan whose hand poses IK does not reach rarely solve it, and spend the budget the
    other grasps need); so are, where the warm start leaves the arm beside a grasp short of its clearance,
    that object's other grasps (:func:`_past_arm_blocks`). Returns the attempt kept (the
    first that solves, else the first), the number of attempts, the blocked objects and whether the time
    ran out before the retries were done. (Where
    the chosen grasps were blocked and another grasp frees them, "the first" is that grasp's attempt.)

    Long: one sequence of guarded retries, each a few lines; split, the order would be harder to read."""
    problem, sp = su.problem, su.sp
    kin = su.kin if su.kin is not None else sp.kin
    attempts, blocked, memo = 1, [], {}
    short = False

    def time_for(what: str) -> bool:
        nonlocal short
        if su.left() > MIN_RETRY_S:
            return True
        short = True
        log.info("no time left for %s", what)
        return False

    rolled = False
    if retries > 0 and unreached_contact(plan, ik_ok) and not plan.grasp_roll:
        # the warm start reaches some keyframe or contact path knot under none of the IK branches tried:
        # no number of iterations reaches it on this plan (IPOPT spends its limit trading the poses), so the
        # grasps turned about the fingers' axis are looked at first, and the first attempt solves the one
        # with the better warm start
        log.info("the warm start leaves %d contact knot(s) unreached: the turned grasps first",
                 unreached_contact(plan, ik_ok))
        rolled = True
        sc, _, _, short_ = warm_start_score(plan, kin, problem.panda_limits(), problem.limits.joint_margin,
                                            problem, sp)
        plan, Q0, ik_ok = roll_grasps(problem, kin, sp, plan, Q0, ik_ok, sc, short_, su.budget)
    if retries > 0 and any(plan.obstacles):
        plan, Q0, ik_ok = _past_arm_blocks(su, kin, plan, Q0, ik_ok)
    out = _attempt(su, plan, Q0, ik_ok)
    if not out.satisfied and any(plan.obstacles):
        blocked = blocked_objects(problem, kin, sp, memo, plan.grasp_roll)
    if blocked and retries > 0 and time_for("other grasps"):
        # the hand blocked under the grasps chosen (no solver can move it: the keyframes fix it relative to
        # the object): the other grasps the blocked objects allow, before anything else is retried
        alt, blocked = free_grasps(problem, kin, sp, plan, blocked, su.budget)
        if alt is not None and time_for("the freed grasps"):
            attempts += 1
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with the grasps %s, turned %s (attempt %d)", again.plan.symmetry_turn,
                         again.plan.grasp_roll, attempts)
            # the retries start from the grasps that free the hand; the blocked ones' failure says nothing more
            out, (plan, Q0, ik_ok), memo = again, alt, {}
    retry = retries > 0 and not blocked

    # a chord no knot fits into and no lift clears repeats itself on a continuation of the same plan
    limit = out.result.outcome is BackendOutcome.ITERATION_LIMIT and not unrefinable_chord(out.report)
    if not out.satisfied and retry and limit and time_for("continuing the first attempt"):
        # IPOPT ran out of iterations: continued once from its last iterate (a fresh barrier from a
        # point near feasibility)
        attempts += 1
        again = _attempt(_share(su, CONTINUE_SHARE), out.plan, out.result.Q, out.ik_ok)
        if again.satisfied:
            log.info("solved from the last iterate of the first attempt (attempt %d)", attempts)
            out = dataclasses.replace(again, n_knots0=out.n_knots0)  # refined knots counted from the first plan
        elif time_for("the clearance continuation"):
            attempts += 2
            again = _clearance_continuation(su, again)
            if again.satisfied:
                log.info("solved by the continuation on the clearance (attempts %d-%d)", attempts - 1, attempts)
                out = again
    tried = {grasp_key(plan)}
    if not out.satisfied and retry and time_for("the other grasps of the objects held where it failed"):
        # the other grasps of the objects whose grasps placed the hand where the solve failed: the arm
        # beside a tall object at a grasp no solver can leave (the grasp search sees the hand, not the arm)
        for _, *alt in regrasp_plans(problem, kin, sp, plan, culprits(problem, out.plan, out.report), tried,
                                     su.budget)[:REGRASP_SOLVES]:
            if not time_for("another grasp of the objects held where it failed"):
                break
            attempts += 1
            tried.add(grasp_key(alt[0]))
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with the grasps turned %s, rolled %s (attempt %d)", alt[0].symmetry_turn,
                         alt[0].grasp_roll, attempts)
                out = again
                break
    if not out.satisfied and retry:
        # another grasp: the next-best symmetry turns of the objects acted on, each solved in turn
        # (none can help where the layout blocks an object whichever way round)
        for alt in alternative_plans(problem, kin, sp, plan, limit=retries, memo=memo, budget=su.budget):
            if grasp_key(alt[0]) in tried:
                continue
            if not time_for("another symmetry turn"):
                break
            tried.add(grasp_key(alt[0]))
            attempts += 1
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with symmetry turns %s (attempt %d)", alt[0].symmetry_turn, attempts)
                out = again
                break
    if not out.satisfied and retry and not rolled and not plan.grasp_roll and time_for("the turned grasps"):
        # then the grasps turned about the fingers' axis, where that gives a better warm start
        sc, _, _, short_ = warm_start_score(plan, kin, problem.panda_limits(), problem.limits.joint_margin,
                                            problem, sp)
        alt = roll_grasps(problem, kin, sp, plan, Q0, ik_ok, sc, short_, su.budget)
        if alt[0] is not plan and grasp_key(alt[0]) not in tried and time_for("the turned grasps"):
            attempts += 1
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with the grasps turned %s (attempt %d)", alt[0].grasp_roll, attempts)
                out = again
    return out, attempts, blocked, short


def _past_arm_blocks(su: _Setup, kin, plan: Plan, Q0: np.ndarray, ik_ok: np.ndarray
                     ) -> tuple[Plan, np.ndarray, np.ndarray]:
    """Before the first solve: where the warm start leaves the arm beside a grasp short of its clearance
    (:func:`~tbbf_planner.transfer.regrasp.arm_blocked`: link 6 or the forearm in a tall object next to the
    grasped one, which the solver can move only along the arm's self-motion), each such object's other
    grasps (:func:`~tbbf_planner.transfer.regrasp.regrasp_plans`), the best kept where it ranks better
    than the grasp chosen (:func:`~tbbf_planner.transfer.regrasp.grasp_rank`)."""
    problem, sp = su.problem, su.sp
    lim, margin = problem.panda_limits(), problem.limits.joint_margin
    for name in arm_blocked(problem, sp, plan, Q0, ik_ok):
        if su.budget is not None and su.budget.spent():
            break
        sc = warm_start_score(plan, kin, lim, margin, problem, sp)[0]
        cur = grasp_rank(problem, sp, plan, Q0, ik_ok, sc, name)
        alts = regrasp_plans(problem, kin, sp, plan, [name], {grasp_key(plan)}, su.budget)
        if alts and alts[0][0] < cur:
            log.info("%s: the arm at its grasp short of its clearance (rank %s); its grasp turned %s, rolled %s "
                     "ranks better (%s)", name, cur, alts[0][1].symmetry_turn, alts[0][1].grasp_roll, alts[0][0])
            plan, Q0, ik_ok = alts[0][1:]
    return plan, Q0, ik_ok


def unreached_contact(plan: Plan, ik_ok: np.ndarray) -> int:
    """How many of ``plan``'s pose-constrained knots (keyframes, contact path knots) its warm start left
    unreached (``ik_ok`` False there)."""
    fixed = np.ones(plan.n, bool)
    fixed[np.asarray(plan.free, int)] = False
    return int((fixed & ~np.asarray(ik_ok, bool)).sum())


def _load(problem: TransferProblem | str | Path, backend: str | None, options: dict
          ) -> tuple[TransferProblem, str, dict]:
    """The problem (loaded from its file), the back-end's name and its options.

    Raises:
        TbbfError: the problem does not load or validate, or the back-end is unknown.
    """
    if isinstance(problem, (str, Path)):
        problem = load_problem(problem)
    if not isinstance(problem, TransferProblem):
        raise ValidationError(f"got {type(problem).__name__}", field="problem",
                              expected="a TransferProblem or a problem file path")
    name = backend or problem.backend.name
    if name not in ("casadi", "drake"):
        raise ValidationError(f"got {name!r}", field="backend", expected="'casadi' or 'drake'")
    overrides = check_options(name, options, file=None, field="options")  # the problem's own: checked on load
    return problem, name, dict(problem.backend.options, **overrides)


def solve(problem: TransferProblem | str | Path, *, backend: str | None = None, diagnose: bool = True,
          retries: int = 2, **options: Any) -> TransferResult:
    """Transfer the demonstration of ``problem`` to its new object poses.

    Args:
        problem: a :class:`TransferProblem` or the path of a problem YAML file.
        backend: ``"casadi"`` or ``"drake"`` (default: the problem's).
        diagnose: on failure, relax the violated families one at a time to name those that block.
        retries: after a failed solve (with ``retries > 0``, first, where the layout blocks the hand at an
            object under the grasps chosen, solved again with the other grasps that object allows
            (:func:`~tbbf_planner.transfer.grasp_search.free_grasps`), then continued once from its last iterate if
            IPOPT ran out of iterations, then the continuation on the clearance, then up to
            :data:`~tbbf_planner.transfer.regrasp.REGRASP_SOLVES` other grasps of the objects held where
            it failed, :func:`~tbbf_planner.transfer.regrasp.regrasp_plans`), how many other symmetric
            grasps to solve with in turn (:func:`~tbbf_planner.transfer.grasp_search.alternative_plans`),
            then (with ``retries > 0``) the grasps turned about the fingers' axis
            (:func:`~tbbf_planner.transfer.grasp_search.roll_grasps`) where that gives a better warm start;
            the first that solves is the result, else the first attempt's failure is (that of the freed
            grasps, where the grasps chosen were blocked and others free them).
        options: back-end options overriding the problem's (``max_iter``, ``tol``, ``time_limit``, ...).

    The whole call keeps to the budget ``time_limit`` (default :data:`TIME_LIMIT_S`), counted as
    ``time_clock`` says (:data:`~tbbf_planner.transfer.budget.BUDGET_CLOCKS`): ``"work"``, the default,
    deterministic work in ws (:mod:`~tbbf_planner.transfer.budget`: the solvers' iterations, the grasp
    search's candidates and inverse kinematics, each weighted by what it costs; ``time_limit`` s become as
    many ws, about what as many CPU seconds buy on an unloaded machine, and a far CPU-clock net stops a
    pathological problem), or the old clocks ``"cpu"`` (this process's CPU time) or ``"wall"``: the
    presolve (:func:`~tbbf_planner.transfer.presolve.presolve`, at most
    :data:`~tbbf_planner.transfer.presolve.PRESOLVE_TIME_S`) first — what it proves is the verdict
    (``INFEASIBLE``, with its findings in ``blocking["presolve"]``) and no solve runs —, then the attempts
    (with ``diagnose``, until :data:`ATTEMPT_SHARE` of the budget; each solver is given what is left),
    then the diagnosis. A failure with the budget spent is ``ITERATION_LIMIT`` (``stats["time_limit_hit"]``;
    ``stats["time_used_s"]``: what was used on the budget's count, ws or s; ``stats["work_used_ws"]``,
    ``"work_by_kind_ws"``, ``"work_counts"``: the work charged; ``"cpu_used_s"``: this call's CPU time;
    ``"safety_net_hit"``: whether the clock net stopped it). The warm start itself is not interrupted.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        problem, name, opts = _load(problem, backend, options)
        clock = str(opts.pop("time_clock", "work"))
        plan = build_plan(problem)
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    budget = float(opts.pop("time_limit", TIME_LIMIT_S))
    whole = Budget.begin(budget, clock, at=t0 if clock == "wall" else c0)
    sp = symbolic_panda()
    pre = presolve(problem, sp, plan, budget=whole, time_s=PRESOLVE_TIME_S)
    t_plan = time.perf_counter() - t0
    if pre.infeasible:
        return _presolved(problem, name, pre, t_plan, budget, clock)
    t1 = time.perf_counter()
    # the grasp search's candidates repeat most of one another's IK calls; those computed are charged
    kin = IKMemo(WorkKin(sp.kin, whole))
    # the turn of a target several objects are handled on (a flip pad), kept to those under which each of
    # them has a grasp whose contact runs IK follows
    screens = target_turns(problem, kin, whole.until(SEARCH_SHARE)) if retries > 0 else []
    plan, Q0, ik_ok = choose_symmetry(problem, kin, plan, sp, whole.until(SEARCH_SHARE), restricted_turns(screens))
    t_ws = time.perf_counter() - t1
    su = _Setup(problem, sp, name, opts, whole.until(ATTEMPT_SHARE if diagnose else 1.0), whole, kin)
    try:
        att, attempts, blocked, short = _attempts(su, plan, Q0, ik_ok, retries)
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a solver crash becomes a status, never a traceback
        log.exception("back-end %s failed", name)
        return TransferResult(TransferStatus.NUMERICAL_FAILURE, message=f"{name} back-end failed: {exc}")
    res, plan = att.result, att.plan
    status = TransferStatus.SOLVED if att.report.satisfied else _STATUS[res.outcome]
    hit = status is not TransferStatus.SOLVED and (short or su.left() <= 0.0 or res.raw_status in _TIME_STATUSES
                                                   or res.budget_limited)
    if hit:
        status = TransferStatus.ITERATION_LIMIT
    stats = {"backend": name, "raw_status": res.raw_status, "iterations": res.iterations,
             "solve_time_s": res.solve_time, "build_time_s": res.build_time, "warm_start_time_s": t_ws,
             "plan_time_s": t_plan, "knots": plan.n, "keyframes": int(plan.keyframes.size),
             "demo_duration_s": float(problem.demo.duration), "warm_start_ik_failures": int((~att.ik_ok).sum()),
             "cost": res.cost, "symmetry_turns": {k: float(v) for k, v in plan.symmetry_turn.items()},
             "grasp_rolls": {k: float(v) for k, v in plan.grasp_roll.items()},
             "refined_knots": int(plan.n - att.n_knots0), "interval_clearance_min_m": att.gap, "attempts": attempts,
             "time_limit_s": budget, "time_clock": clock, "time_used_s": whole.used(), "time_limit_hit": bool(hit),
             "presolve": pre.to_dict(), "target_screen": [x.to_dict() for x in screens], **whole.to_dict()}
    message = f"{status.value}: {name} ({res.raw_status}) in {res.solve_time:.2f} s, {plan.n} knots"
    if hit:
        message += f"; stopped by the time limit ({budget:g} {'ws of work' if clock == 'work' else 's ' + clock})"
        if whole.ledger.net_hit:
            message += " (by its CPU-clock net)"
    blocking: dict[str, list] = {}
    if status is not TransferStatus.SOLVED:
        blocking = _blocking(su, att, blocked, diagnose)
        stats.update(whole.to_dict())  # the diagnosis's work too
        message += _blocking_message(blocking) + "".join(f"; {c}" for c in [unrefinable_chord(att.report)] if c)
        message += "".join(f"; {x.target}: under none of its turns can the arm follow the contact runs of every "
                           f"object handled on it (IK tracking; each turn serves only some)" for x in screens if x.conflict)
    stats["total_time_s"], stats["cpu_used_s"] = time.perf_counter() - t0, time.process_time() - c0
    path = _joint_path(problem, plan, res.Q, name, res.expressed)
    return TransferResult(status, path, att.report, stats, message, blocking)


def _presolved(problem: TransferProblem, name: str, pre: Presolve, t_plan: float, budget: float,
               clock: str) -> TransferResult:
    """The result of a problem the presolve found infeasible: no path, no report; ``blocking`` names the
    segments, the families the findings make unsatisfiable, the keyframes and the findings themselves."""
    f = pre.findings
    segs = sorted({(x.segment, x.therblig, x.object) for x in f})
    blocking: dict[str, list] = {
        "segments": [{"index": i, "therblig": t, "object": o} for i, t, o in segs],
        "families": sorted({m for x in f for m in x.families}),
        "unreachable_keyframes": [{"segment": x.segment, "therblig": x.therblig, "object": x.object, "knot": x.knot,
                                   "frame": x.frame, "position_error_m": x.shortfall if x.unit == "m" else None}
                                  for x in f if x.reason in ("out_of_reach", "keyframe_unreachable", "no_grasp")],
        "blocked_objects": [{"object": x.object, "hand_margin_m": -x.shortfall, "against": x.against}
                            for x in f if x.reason == "hand_blocked"],
        "presolve": [x.to_dict() for x in f]}
    stats = {"backend": name, "raw_status": "presolve", "iterations": 0, "plan_time_s": t_plan, "attempts": 0,
             "demo_duration_s": float(problem.demo.duration), "time_limit_s": budget, "time_clock": clock,
             "time_limit_hit": False, "presolve": pre.to_dict(), "total_time_s": t_plan}
    message = f"infeasible: found before the solve in {pre.time_s:.2f} s (CPU): {pre.message()}"
    return TransferResult(TransferStatus.INFEASIBLE, None, None, stats, message, blocking)


def _blocking(su: _Setup, att: Attempt, blocked: list[dict], diagnose: bool) -> dict[str, list]:
    """The :attr:`TransferResult.blocking` record of a failed attempt (with the diagnosis's trial solves
    if ``diagnose``)."""
    report, plan = att.report, att.plan
    blocking: dict[str, list] = {"segments": report.violated_segments(), "families": report.violated_families()}
    blocking["unreachable_keyframes"] = unreachable_keyframes(plan, su.sp.kin, att.ik_ok)
    if diagnose:
        blocking["families_blocking"], blocking["families_conflicting"] = diagnose_families(
            su.problem, plan, att.families, su.sp, att.Q0, su.backend, su.options, report, su.whole)
    blocking["blocked_objects"] = blocked
    return blocking


def _grasps_message(b: dict) -> str:
    """The other grasps a blocked object was checked with
    (:func:`~tbbf_planner.transfer.grasp_search.free_grasps`), as a clause of the one-line message."""
    g = b["grasps"]
    if not g:
        return ", and no time was left to check its other grasps"
    tracked = [x for x in g if x["trackable"] and "blocks" not in x]
    best = max(tracked, key=lambda x: x["hand_margin_m"]) if tracked else None
    out = (f", nor any of the {len(g)} grasps checked (its symmetry turns, turned about the fingers' axis by up to "
           f"{max(abs(x['roll_rad']) for x in g):.2f} rad" + ("" if b.get("complete", True) else
                                                             "; the time ran out before the rest") + ")")
    if best is not None:
        out += f": at best {-1e3 * best['hand_margin_m']:.1f} mm short of its clearance from {best['against']}"
    others = sorted({x["blocks"] for x in g if "blocks" in x})
    if others:
        out += (f"; {sum('blocks' in x for x in g)} of them clear it but block the hand at "
                + ", ".join(others) + " (the same grasp places it there)")
    return out


def _blocking_message(blocking: dict[str, list]) -> str:
    """What blocks a failed solve, as the tail of its one-line message."""
    message = ""
    for b in blocking["blocked_objects"]:
        message += (f"; the hand at the keyframes of {b['object']} is {-1e3 * b['hand_margin_m']:.1f} mm short "
                    f"of its clearance from {b['against']} whichever way round it is taken with the grasp "
                    "turns chosen (no other symmetry turn can free it)")
        if "grasps" in b:
            message += _grasps_message(b)
    unr = blocking["unreachable_keyframes"]
    if unr:
        message += "; unreachable keyframes (IK) in segment(s) " + ", ".join(
            sorted({f"{u['segment']} {u['therblig']}({u['object']})" for u in unr}))
    if blocking.get("families_blocking"):
        message += "; relaxing " + ", ".join(blocking["families_blocking"]) + " alone makes it feasible"
    if blocking.get("families_conflicting"):
        message += ("; satisfied at the last iterate but in conflict with it (dropping one alone makes "
                    "the problem feasible): " + ", ".join(blocking["families_conflicting"]))
    segs = ", ".join(f"{s['index']} {s['therblig']}({s['object'] or '-'})" for s in blocking["segments"])
    return message + f"; violated at the last iterate in segment(s) {segs}: {', '.join(blocking['families'])}"


def _joint_path(problem: TransferProblem, plan: Plan, Q: np.ndarray, backend: str,
                expressed: dict[str, bool]) -> JointPath:
    return JointPath(q=np.asarray(Q, float), t_demo=plan.t.copy(), segment=plan.seg.astype(np.int64),
                     segments=plan.knot_segments, wrench_W=plan.wrench_W.copy(),
                     events=tuple(GripperEvent(k, a, o) for k, a, o in plan.events),
                     meta={"backend": backend, "demo_frames": plan.frames.tolist(),
                           "problem": problem.source,
                           "plan": plan_meta(problem, plan, expressed, backend)}).validate()
