"""Knot refinement: knots where a solved path cuts an object BETWEEN two knots, and the solve again."""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from tbbf_planner.transfer.active_set import solve_active_set
from tbbf_planner.transfer.backends import BackendResult
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.clearance import chord_shortfalls, interval_clearance
from tbbf_planner.transfer.constraints import build_families
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.report import ConstraintReport, with_between_knot_clearance
from tbbf_planner.transfer.retarget import Plan, build_plan

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["LIFT_MARGIN", "LIFT_PROGRESS", "MAX_LIFT", "REFINE_ROUNDS", "Refinement", "refine_knots", "unrefinable_chord"]

log = logging.getLogger(__name__)

#: rounds of knot refinement after a solve (each adds the midpoint frame of every Transport interval whose
#: path comes closer to an object than half the clearance between its knots)
REFINE_ROUNDS = 6
#: share of the clearance by which a lift (:attr:`~tbbf_planner.transfer.retarget.Plan.lifts`) raises the
#: two knots' rows beyond the chord's shortfall (the chord's sag changes as the knots move)
LIFT_MARGIN = 0.25
#: share of the clearance that the lifts of one row may add up to; a chord still short after that is
#: left as it is (:func:`unrefinable_chord`)
MAX_LIFT = 2.0
#: m, how much a lift round must raise the worst stuck chord's clearance for another lift round to be
#: tried (a lift of rows the plan does not constrain there, e.g. a held object at a transport's end knot,
#: moves nothing, and each round is a solve)
LIFT_PROGRESS = 1e-3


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
    let the path jump past the object next to it). Once no interval left can be split, a chord between
    two knots at adjacent demonstration frames (no knot fits between them) that still enters an object
    or the table has the rows of the spheres it takes closer than half the clearance — against that
    object or the table — raised at both knots by the shortfall plus :data:`LIFT_MARGIN` of the clearance
    (:attr:`~tbbf_planner.transfer.retarget.Plan.lifts`, at most :data:`MAX_LIFT` of the clearance per row
    in all); a path whose knots alone clear every chord is never lifted. The plan is rebuilt with the same
    symmetry turns, and the solver restarts from the solution interpolated onto the new knots (and, with
    the option ``warm_duals``, from its multipliers, row by row where a row constrains the same frame:
    :mod:`~tbbf_planner.transfer.duals`).
    The refined problem's result is kept whatever it is (a path through an object is not a solution: the
    report's ``between_knot_clearance`` entries
    (:func:`~tbbf_planner.transfer.report.with_between_knot_clearance`) fail where a chord still enters an
    object or the table; where that chord could be neither split nor lifted further, the report's
    ``meta["unrefinable_chord"]`` names it, :func:`unrefinable_chord`). No round starts once ``budget`` is
    spent."""
    clearance = problem.limits.clearance
    turns = {k: plan.symmetry_turn.get(k, 0.0) for k in problem.X_WO_demo}
    # knots a previous refinement added stay (a solve continued from a refined plan's last iterate)
    triplets: list[tuple[int, int, int]] = [tuple(int(plan.frames[k]) for k in t) for t in plan.ties]
    lifts = dict(plan.lifts)
    gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    lifted_at = None  # the worst stuck chord's clearance when the last lift round started
    for round_ in range(REFINE_ROUNDS):
        if not report.satisfied or (budget is not None and budget.spent()):
            break
        bad = np.flatnonzero(gaps < 0.5 * clearance)
        f = plan.frames
        new = [(int(f[k]), int(f[k] + f[k + 1]) // 2, int(f[k + 1])) for k in bad if f[k + 1] - f[k] >= 2]
        # lifts only once no knot is left to add (a path the knots alone clear stays as it was)
        stuck = [int(k) for k in bad if f[k + 1] - f[k] < 2 and gaps[k] < 0.0]
        worst = float(min(gaps[k] for k in stuck)) if stuck else None
        if not new and lifted_at is not None and worst is not None and worst < lifted_at + LIFT_PROGRESS:
            log.info("knot refinement: the last lift raised the worst chord by under %.1f mm; no more lifts",
                     LIFT_PROGRESS * 1e3)
            break
        lifted = 0 if new else _lift_chords(plan, sp, res.Q, stuck, clearance, lifts)
        if not new and not lifted:
            break
        lifted_at = worst if lifted else None
        log.info("knot refinement %d: %d interval(s) closer than %.3f m to an object (worst %.3f m); %d knot(s) "
                 "added, %d row(s) lifted", round_ + 1, bad.size, 0.5 * clearance, float(gaps.min()), len(new),
                 lifted)
        triplets += new
        plan_r = dataclasses.replace(build_plan(problem, turns, triplets, rolls=plan.grasp_roll), lifts=dict(lifts))
        Q0 = np.stack([np.interp(plan_r.frames, plan.frames, res.Q[:, j]) for j in range(7)], axis=1)
        families = build_families(problem, plan_r, sp)
        plan = plan_r
        res, report = solve_active_set(problem, plan, families, sp, Q0, name, opts, budget, res.keyed_duals)
        gaps = interval_clearance(plan, sp, res.Q, clearance, max_step=clearance)
    finite = gaps[np.isfinite(gaps)]
    if finite.size and finite.min() < 0.5 * clearance:
        log.info("knot refinement: the path still comes %.3f m close to an object between two knots", finite.min())
    report = with_between_knot_clearance(report, plan, gaps)
    chord = None if report.satisfied else _dead_end(plan, sp, res.Q, gaps, clearance, lifts)
    if chord is not None:
        report = dataclasses.replace(report, meta=dict(report.meta, unrefinable_chord=chord))
    return Refinement(plan, families, res, report, Q0, float(finite.min()) if finite.size else None)


def _lift_chords(plan: Plan, sp: SymbolicPanda, Q: np.ndarray, stuck: list[int], clearance: float,
                 lifts: dict) -> int:
    """Raise, in ``lifts``, the rows of both knots of each interval of ``stuck`` (adjacent demonstration
    frames, a chord into an object or the table) that its chord takes below half the clearance, by the
    shortfall plus :data:`LIFT_MARGIN` of the clearance (rows already lifted by :data:`MAX_LIFT` of it are
    left); the number of rows lifted."""
    n = 0
    for k in stuck:
        for (item, against), short in chord_shortfalls(plan, sp, Q, k, clearance, 0.5 * clearance).items():
            if against == "self":
                continue
            keys = [(int(plan.frames[j]), item, against) for j in (k, k + 1)]
            if max(lifts.get(key, 0.0) for key in keys) >= MAX_LIFT * clearance:
                continue
            for key in keys:
                lifts[key] = min(lifts.get(key, 0.0) + short + LIFT_MARGIN * clearance, MAX_LIFT * clearance)
            n += 2
    return n


def _dead_end(plan: Plan, sp: SymbolicPanda, Q: np.ndarray, gaps: np.ndarray, clearance: float,
              lifts: dict) -> dict | None:
    """The chord that keeps the path in an object or the table where no knot fits (adjacent frames), as
    :func:`unrefinable_chord` reads it; ``None`` where the worst chord into something could still be split."""
    bad = np.flatnonzero(np.isfinite(gaps) & (gaps < 0.0))
    if bad.size == 0:
        return None
    k = int(bad[int(np.argmin(gaps[bad]))])
    f = plan.frames
    if f[k + 1] - f[k] >= 2:
        return None
    short = chord_shortfalls(plan, sp, Q, k, clearance, 0.0)
    (item, against), depth = max(short.items(), key=lambda kv: kv[1]) if short else ((-1, "?"), -float(gaps[k]))
    names = [s.link for s in sp.sphere_list]
    seg = plan.segments[plan.seg[k]]
    return {"segment": int(plan.seg[k]), "therblig": seg.therblig.code, "object": seg.obj,
            "frames": [int(f[k]), int(f[k + 1])], "against": against,
            "sphere": names[item] if 0 <= item < len(names) else ("held object" if item >= 0 else "?"),
            "depth_m": float(depth), "lift_m": float(max((v for (fr, i, o), v in lifts.items()
                                                          if fr in (f[k], f[k + 1]) and o == against), default=0.0))}


def unrefinable_chord(report: ConstraintReport | None) -> str:
    """One line naming the chord that :func:`refine_knots` could neither split nor lift out of an object
    (its report's ``meta["unrefinable_chord"]``), or ``""``."""
    c = (report.meta or {}).get("unrefinable_chord") if report is not None else None
    if not c:
        return ""
    return (f"the chord between adjacent frames {c['frames'][0]}-{c['frames'][1]} of segment {c['segment']} "
            f"({c['therblig']} {c['object']}) takes the {c['sphere']} {1000 * c['depth_m']:.1f} mm into "
            f"{c['against']} (its knots' rows lifted by {1000 * c['lift_m']:.1f} mm; no knot fits between them)")
