"""Diagnosis of a failed transfer: which constraint families block it (relaxed one group at a time) and
which keyframes inverse kinematics cannot reach at all."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.transfer.active_set import solve_active_set
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.constraints import FAMILY_CLASSES
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.report import BETWEEN_KNOTS, ConstraintReport
from tbbf_planner.transfer.retarget import Plan

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["GROUPS", "diagnose_families", "unreachable_keyframes"]

log = logging.getLogger(__name__)


def _groups() -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for c in FAMILY_CLASSES:
        out.setdefault(c.diagnosis_group, []).append(c.name)
    return {k: tuple(v) for k, v in out.items()}


#: Families relaxed together by the diagnosis (:attr:`Family.diagnosis_group`), in the order it tries them
#: (:data:`~tbbf_planner.transfer.constraints.FAMILY_CLASSES`).
GROUPS: dict[str, tuple[str, ...]] = _groups()

#: iterations and seconds at most of each trial solve of the diagnosis (the back-end's ``max_cpu_time``:
#: ws of work on a work budget, :mod:`~tbbf_planner.transfer.budget`, CPU seconds otherwise)
TRIAL_MAX_ITER, TRIAL_MAX_CPU_S = 150, 5.0


def diagnose_families(problem: TransferProblem, plan: Plan, families: list[Family], sp: SymbolicPanda,
                      Q0: np.ndarray, name: str, opts: dict, report: ConstraintReport,
                      budget: Budget | None = None) -> tuple[list[str], list[str]]:
    """Which families keep the problem infeasible, as two lists:

    - blocking: violated families (or groups of them, see :data:`GROUPS`) whose removal alone makes the
      rest satisfiable;
    - conflicting: families the last iterate satisfies, but whose removal alone (every violated family
      kept) makes the problem satisfiable — what a violated keyframe is up against (the table under a
      stretched arm's wrist, the singularity margin at the edge of the workspace, ...); empty when
      dropping any one of them solves (then the solve itself, not a conflict, failed).

    Each trial is a short solve (at most :data:`TRIAL_MAX_ITER` iterations, :data:`TRIAL_MAX_CPU_S` s), and
    none starts once ``budget`` is spent (the trials not run say nothing, so the lists may be shorter); on
    a work budget each trial's work is charged to it, so which trials run does not depend on the machine's
    load."""
    blocking, conflicting = [], []
    opts = dict(opts, max_iter=min(int(opts.get("max_iter", 300)), TRIAL_MAX_ITER),
                max_cpu_time=min(float(opts.get("max_cpu_time", 20.0)), TRIAL_MAX_CPU_S))
    # the between-knot clearance is no family of the NLP (knot refinement enforces it): nothing to relax
    violated = set(report.violated_families()) - {BETWEEN_KNOTS}
    if not violated:
        log.info("diagnosis: only the between-knot clearance fails (the path cuts an object between knots)")
        return blocking, conflicting
    present = {f.name for f in families}

    def satisfiable_without(members) -> bool:
        if budget is not None and budget.spent():
            return False
        rest = [f for f in families if f.name not in members]
        try:
            _, rep = solve_active_set(problem, plan, rest, sp, Q0, name, opts, budget)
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
        if budget is not None and budget.spent():
            break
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


def unreachable_keyframes(plan: Plan, kin: PandaKinematics, ik_ok: np.ndarray) -> list[dict]:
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
