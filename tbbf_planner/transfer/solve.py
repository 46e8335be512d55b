"""``solve(problem) -> TransferResult``: retarget, choose the symmetric grasps, warm start, optimise,
report; on failure retry with the next-best grasps, then diagnose.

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
from tbbf_planner.transfer.constraints import build_families
from tbbf_planner.transfer.diagnose import diagnose_families, unreachable_keyframes
from tbbf_planner.transfer.evaluator import plan_meta
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.grasp_search import (GRASP_ROLLS, alternative_plans, blocked_objects, choose_symmetry,
                                                roll_grasps)
from tbbf_planner.transfer.kinematics import SymbolicPanda, symbolic_panda
from tbbf_planner.transfer.options import check_options
from tbbf_planner.transfer.problem import TransferProblem, load_problem
from tbbf_planner.transfer.refine import refine_knots
from tbbf_planner.transfer.report import ConstraintReport
from tbbf_planner.transfer.retarget import Plan, build_plan
from tbbf_planner.transfer.warm_start import warm_start_score

__all__ = ["Attempt", "TransferResult", "TransferStatus", "solve"]

log = logging.getLogger(__name__)


class TransferStatus(enum.StrEnum):
    """Outcome of a transfer solve."""

    SOLVED = "solved"                        #: every constraint family satisfied (the report says so)
    INFEASIBLE = "infeasible"                #: the solver found (or the report shows) no feasible path
    ITERATION_LIMIT = "iteration_limit"      #: stopped by the iteration / time limit, constraints violated
    NUMERICAL_FAILURE = "numerical_failure"  #: the solver failed for numerical reasons
    INVALID_INPUT = "invalid_input"          #: the problem did not validate (see ``message``)


#: the transfer's status where the report is not satisfied, by the back-end's outcome (a back-end that
#: says solved while the report is not satisfied failed numerically)
_STATUS = {BackendOutcome.SOLVED: TransferStatus.NUMERICAL_FAILURE,
           BackendOutcome.INFEASIBLE: TransferStatus.INFEASIBLE, BackendOutcome.ITERATION_LIMIT: TransferStatus.ITERATION_LIMIT,
           BackendOutcome.NUMERICAL_FAILURE: TransferStatus.NUMERICAL_FAILURE}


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
            :func:`~tbbf_planner.transfer.diagnose.diagnose_families`.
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
    """What every attempt of one :func:`solve` shares."""

    problem: TransferProblem
    sp: SymbolicPanda
    backend: str
    options: dict


def _attempt(su: _Setup, plan: Plan, Q0: np.ndarray, ik_ok: np.ndarray) -> Attempt:
    """Solve ``plan`` from ``Q0`` (active set, then knot refinement)."""
    n0 = plan.n
    families = build_families(su.problem, plan, su.sp)
    res, report = solve_active_set(su.problem, plan, families, su.sp, Q0, su.backend, su.options)
    frames0 = plan.frames
    r = refine_knots(su.problem, plan, families, su.sp, res, report, Q0, su.backend, su.options)
    if r.plan.n != frames0.size:  # refined: the added knots are Transport knots, not IK keyframes
        ok_r = np.ones(r.plan.n, bool)
        ok_r[np.searchsorted(r.plan.frames, frames0)] = ik_ok
        ik_ok = ok_r
    return Attempt(r.plan, r.families, r.result, r.report, r.Q0, r.gap, ik_ok, n0)


def _attempts(su: _Setup, plan: Plan, Q0: np.ndarray, ik_ok: np.ndarray, retries: int
              ) -> tuple[Attempt, int, list[dict]]:
    """The first attempt, then (if it fails and ``retries > 0``, unless the layout blocks an object
    whichever way round) the retries in turn: its last iterate continued once after an iteration limit,
    the next-best symmetry turns, the grasps turned about the fingers' axis. Returns the attempt kept (the
    first that solves, else the first), the number of attempts and the blocked objects."""
    problem, sp = su.problem, su.sp
    attempts, blocked, memo = 1, [], {}
    out = _attempt(su, plan, Q0, ik_ok)
    if not out.satisfied and any(plan.obstacles):
        blocked = blocked_objects(problem, sp.kin, sp, memo, plan.grasp_roll)
    retry = retries > 0 and not blocked
    if not out.satisfied and retry and out.result.outcome is BackendOutcome.ITERATION_LIMIT:
        # IPOPT ran out of iterations: continued once from its last iterate (a fresh barrier from a
        # point near feasibility)
        attempts += 1
        again = _attempt(su, out.plan, out.result.Q, out.ik_ok)
        if again.satisfied:
            log.info("solved from the last iterate of the first attempt (attempt %d)", attempts)
            out = dataclasses.replace(again, n_knots0=out.n_knots0)  # refined knots counted from the first plan
    if not out.satisfied and retry:
        # another grasp: the next-best symmetry turns of the objects acted on, each solved in turn
        # (none can help where the layout blocks an object whichever way round)
        for alt in alternative_plans(problem, sp.kin, sp, plan, limit=retries, memo=memo):
            attempts += 1
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with symmetry turns %s (attempt %d)", alt[0].symmetry_turn, attempts)
                out = again
                break
    if not out.satisfied and retry and not plan.grasp_roll:
        # then the grasps turned about the fingers' axis, where that gives a better warm start
        sc, _, _, short = warm_start_score(plan, sp.kin, problem.panda_limits(), problem.limits.joint_margin,
                                           problem, sp)
        alt = roll_grasps(problem, sp.kin, sp, plan, Q0, ik_ok, sc, short)
        if alt[0] is not plan:
            attempts += 1
            again = _attempt(su, *alt)
            if again.satisfied:
                log.info("solved with the grasps turned %s (attempt %d)", alt[0].grasp_roll, attempts)
                out = again
    return out, attempts, blocked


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
        retries: after a failed solve (with ``retries > 0``, first continued once from its last iterate if
            IPOPT ran out of iterations), how many other symmetric grasps to solve with in turn
            (:func:`~tbbf_planner.transfer.grasp_search.alternative_plans`), then (with ``retries > 0``)
            the grasps turned about the fingers' axis (:func:`~tbbf_planner.transfer.grasp_search.roll_grasps`)
            where that gives a better warm start; the first that solves is the result, else the first
            attempt's failure is.
        options: back-end options overriding the problem's (``max_iter``, ``tol``, ...).
    """
    t0 = time.perf_counter()
    try:
        problem, name, opts = _load(problem, backend, options)
        plan = build_plan(problem)
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    sp = symbolic_panda()
    t_plan = time.perf_counter() - t0
    t1 = time.perf_counter()
    plan, Q0, ik_ok = choose_symmetry(problem, sp.kin, plan, sp)
    t_ws = time.perf_counter() - t1
    su = _Setup(problem, sp, name, opts)
    try:
        att, attempts, blocked = _attempts(su, plan, Q0, ik_ok, retries)
    except TbbfError as exc:
        return TransferResult(TransferStatus.INVALID_INPUT, message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a solver crash becomes a status, never a traceback
        log.exception("back-end %s failed", name)
        return TransferResult(TransferStatus.NUMERICAL_FAILURE, message=f"{name} back-end failed: {exc}")
    res, plan = att.result, att.plan
    status = TransferStatus.SOLVED if att.report.satisfied else _STATUS[res.outcome]
    stats = {"backend": name, "raw_status": res.raw_status, "iterations": res.iterations,
             "solve_time_s": res.solve_time, "build_time_s": res.build_time, "warm_start_time_s": t_ws,
             "plan_time_s": t_plan, "knots": plan.n, "keyframes": int(plan.keyframes.size),
             "demo_duration_s": float(problem.demo.duration), "warm_start_ik_failures": int((~att.ik_ok).sum()),
             "cost": res.cost, "symmetry_turns": {k: float(v) for k, v in plan.symmetry_turn.items()},
             "grasp_rolls": {k: float(v) for k, v in plan.grasp_roll.items()},
             "refined_knots": int(plan.n - att.n_knots0), "interval_clearance_min_m": att.gap, "attempts": attempts}
    message = f"{status.value}: {name} ({res.raw_status}) in {res.solve_time:.2f} s, {plan.n} knots"
    blocking: dict[str, list] = {}
    if status is not TransferStatus.SOLVED:
        blocking = _blocking(su, att, blocked, diagnose)
        message += _blocking_message(blocking)
    stats["total_time_s"] = time.perf_counter() - t0
    path = _joint_path(problem, plan, res.Q, name, res.expressed)
    return TransferResult(status, path, att.report, stats, message, blocking)


def _blocking(su: _Setup, att: Attempt, blocked: list[dict], diagnose: bool) -> dict[str, list]:
    """The :attr:`TransferResult.blocking` record of a failed attempt (with the diagnosis's trial solves
    if ``diagnose``)."""
    report, plan = att.report, att.plan
    blocking: dict[str, list] = {"segments": report.violated_segments(), "families": report.violated_families()}
    blocking["unreachable_keyframes"] = unreachable_keyframes(plan, su.sp.kin, att.ik_ok)
    if diagnose:
        blocking["families_blocking"], blocking["families_conflicting"] = diagnose_families(
            su.problem, plan, att.families, su.sp, att.Q0, su.backend, su.options, report)
    blocking["blocked_objects"] = blocked
    return blocking


def _blocking_message(blocking: dict[str, list]) -> str:
    """What blocks a failed solve, as the tail of its one-line message."""
    message = ""
    for b in blocking["blocked_objects"]:
        message += (f"; the hand at the keyframes of {b['object']} is {-1e3 * b['hand_margin_m']:.1f} mm short "
                    f"of its clearance from {b['against']} whichever way round it is taken, its grasp turned "
                    f"about the fingers' axis by up to {max(GRASP_ROLLS):.2f} rad or not (the layout blocks the "
                    "task as demonstrated)")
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
