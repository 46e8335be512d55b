"""Knot refinement: knots where a solved path cuts an object BETWEEN two knots, and the solve again."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from tbbf_planner.transfer.active_set import solve_active_set
from tbbf_planner.transfer.backends import BackendResult
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.clearance import interval_clearance
from tbbf_planner.transfer.constraints import build_families
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.report import ConstraintReport, with_between_knot_clearance
from tbbf_planner.transfer.retarget import Plan, build_plan

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["REFINE_ROUNDS", "Refinement", "refine_knots"]

log = logging.getLogger(__name__)

#: rounds of knot refinement after a solve (each adds the midpoint frame of every Transport interval whose
#: path comes closer to an object than half the clearance between its knots)
REFINE_ROUNDS = 6


class Refinement(NamedTuple):
    """What :func:`refine_knots` ends with: the (refined) plan and its families, the last solve and its
    report (with the between-knot entries), that solve's warm start, and ``gap``, the smallest
    between-knot clearance of the final path (m; ``None`` if none was checked)."""

    plan: Plan
    families: list[Family]
    result: BackendResult
    report: ConstraintReport
    Q0: np.ndarray
    gap: float | None


def refine_knots(problem: TransferProblem, plan: Plan, families: list[Family], sp: SymbolicPanda,
                 res: BackendResult, report: ConstraintReport, Q0: np.ndarray, name: str,
                 opts: dict, budget: Budget | None = None) -> Refinement:
    """Make knots where the solved path cuts an object BETWEEN two knots, and solve again.

    The clearance families bound the distance at the knots; between two Transport knots (the joint path
    is interpolated there) the arm or the held object can pass through an object the knots clear. After a
    solve whose report is satisfied, :func:`~tbbf_planner.transfer.clearance.interval_clearance` samples
    each interval (densely enough that no sphere moves more than the clearance between two samples);
    where the distance falls below half the clearance, the demonstration frame midway between the two
    knots becomes a knot tied to their chord (the ``refined_knot`` family: a free knot there would only
    let the path jump past the object next to it), the plan is rebuilt with the same symmetry turns, and
    the solver restarts from the solution interpolated onto the new knots (and, with the option
``warm_duals``, from its multipliers, row by row where a row constrains the same frame:
:mod:`~tbbf_planner.transfer.duals`). The refined problem's result is
    kept whatever it is (a path through an object is not a solution: the report's
    ``between_knot_clearance`` entries (:func:`~tbbf_planner.transfer.report.with_between_knot_clearance`)
    fail where a chord still enters an object or the table). No round starts once ``budget`` is spent."""
    clearance = problem.limits.clearance
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}
    # knots a previous refinement added stay (a solve continued from a refined plan's last iterate)
    triplets: list[tuple[int, int, int]] = [tuple(int(plan.frames[k]) for k in t) for t in plan.ties]
    gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    for round_ in range(REFINE_ROUNDS):
        if not report.satisfied or (budget is not None and budget.spent()):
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
        res, report = solve_active_set(problem, plan, families, sp, Q0, name, opts, budget, res.keyed_duals)
        gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    finite = gaps[np.isfinite(gaps)]
    if finite.size and finite.min() < 0.5 * clearance:
        log.info("knot refinement: the path still comes %.3f m close to an object between two knots", finite.min())
    report = with_between_knot_clearance(report, plan, gaps)
    return Refinement(plan, families, res, report, Q0, float(finite.min()) if finite.size else None)
