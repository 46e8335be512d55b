"""The active-set loop: a back-end receives only the rows of some families that lie near their bounds at
the warm start (:attr:`~tbbf_planner.transfer.family.Family.prune`); rows found violated, or close to
their bound, after a solve join the solver's row masks and the solve is repeated from its last iterate.
The report always evaluates every row. With :func:`warm_duals_on`, each solve after the first starts from
the previous one's multipliers too (:mod:`~tbbf_planner.transfer.duals`), and the last solve's multipliers,
keyed by what each row constrains, leave with its result (:attr:`BackendResult.keyed_duals`) for the next
solve of a refined plan."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.transfer.backends import BackendOutcome, BackendResult, get_backend
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.constraints import FAMILY_CLASSES
from tbbf_planner.transfer.duals import KeyedDuals, keyed, unkeyed
from tbbf_planner.transfer.family import Family, NumericCache, evaluate_numeric
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.report import ConstraintReport, build_report
from tbbf_planner.transfer.retarget import Plan

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["ACTIVE_SET_ROUNDS", "PRUNE", "PRUNE_DRAKE", "WARM_DUALS", "initial_masks", "prune_table",
           "solve_active_set", "warm_duals_on"]

log = logging.getLogger(__name__)

#: solves at most, each from the last one's iterate with the rows it came near added
ACTIVE_SET_ROUNDS = 4
#: the default of the CasADi option ``warm_duals``: whether a solve that continues another (the active set's
#: next round, a refined plan's solve, the full-clearance stage of the clearance continuation) starts from
#: its multipliers as well as its primal point. On fresh problems (A/B in one run, 32 problems, the same
#: verdicts) those solves took 57 % fewer IPOPT iterations in all (one refinement round of another
#: problem took more); from the primal point alone, with the multipliers at zero, IPOPT can wander off
#: even a converged point
WARM_DUALS = True


def warm_duals_on(backend: str, options: dict) -> bool:
    """Whether solves of ``backend`` with ``options`` carry multipliers from one to the next (IPOPT through
    CasADi only: the option ``warm_duals``, default :data:`WARM_DUALS`)."""
    return backend == "casadi" and options.get("solver", "ipopt") == "ipopt" and bool(
        options.get("warm_duals", WARM_DUALS))


def prune_table(backend: str) -> dict[str, tuple[str, float]]:
    """Family name -> ``(kind, near)``: how the active set prunes each family's rows for ``backend``
    (:attr:`Family.prune`); the families not listed reach the solver whole."""
    return {c.name: c.prune[backend] for c in FAMILY_CLASSES if backend in c.prune}


#: the pruning for the CasADi back-end (:func:`prune_table`)
PRUNE = prune_table("casadi")
#: the pruning for the Drake back-end: the joint-speed rows too (one LinearConstraint per row is costly
#: there)
PRUNE_DRAKE = prune_table("drake")


def initial_masks(families: list[Family], Q0: np.ndarray, sp: SymbolicPanda,
                  prune: dict[str, tuple[str, float]] | None = None,
                  cache: NumericCache | None = None) -> dict[str, np.ndarray]:
    """Row masks (family name -> bool array over its full rows) of the rows near their bounds at ``Q0``
    (``prune``, default :data:`PRUNE`): margin below ``near`` (``"abs"``), below ``(1 - near)`` of half
    the bounds' span (``"rel"``), or value below the family's clearance plus ``near`` (``"distance"``:
    the sphere-object pairs, which keeps the graph small)."""
    prune = PRUNE if prune is None else prune
    masks = {}
    for f in families:
        if f.name not in prune:
            continue
        kind, near = prune[f.name]
        g, rows = evaluate_numeric(f, Q0, sp, cache)
        if kind == "distance":
            masks[f.name] = g < f.clearance + near
            continue
        _, margin = f.measure(g, rows.lb, rows.ub)
        if kind == "rel":
            span = np.minimum(rows.ub - rows.lb, 1e19)
            masks[f.name] = margin < (1.0 - near) * 0.5 * span
        else:
            masks[f.name] = margin < near
    return masks


def _near_rows(f: Family, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, kind: str) -> np.ndarray:
    """The rows violated, or within 10 % (relative pruning) / 5 mm (the others) of their bound."""
    _, margin = f.measure(g, lb, ub)
    if kind == "rel":
        return margin < 0.1 * 0.5 * np.minimum(ub - lb, 1e19)
    return margin < 0.005


def solve_active_set(problem: TransferProblem, plan: Plan, families: list[Family], sp: SymbolicPanda,
                     Q0: np.ndarray, backend_name: str, options: dict, budget: Budget | None = None,
                     duals0: KeyedDuals | None = None) -> tuple[BackendResult, ConstraintReport]:
    """Solve with the back-end ``backend_name`` from ``Q0`` on the pruned rows, adding the rows a solve
    comes near and solving again (at most :data:`ACTIVE_SET_ROUNDS` times, while the back-end solves and,
    with a ``budget``, while some of it is left: each solve is given what is left, and a work budget is
    charged what each solve did, :mod:`~tbbf_planner.transfer.budget`); the last result and its
    report (every row). Where :func:`warm_duals_on`, the first solve starts from the multipliers
    ``duals0`` (another plan's, keyed: read on this plan's rows), each later one from the previous
    round's, and the result carries its own keyed (:attr:`BackendResult.keyed_duals`)."""
    be = get_backend(backend_name)
    prune = prune_table(backend_name)
    cache = NumericCache()
    masks = initial_masks(families, Q0, sp, prune, cache)
    Q_start = Q0
    warm = warm_duals_on(backend_name, options)
    duals = unkeyed(duals0, families, plan, Q0, sp, cache) if warm else None
    for round_ in range(ACTIVE_SET_ROUNDS):
        kw = {"duals": duals} if duals is not None else {}
        res = be.solve(families, sp, plan, Q_start, options, masks, budget=budget, **kw)
        report = build_report(problem, plan, families, sp, res.Q, res.expressed, backend_name, cache)
        duals = res.duals if warm else None
        grow = False
        for f in families:
            if f.name not in masks:
                continue
            g, rows = evaluate_numeric(f, res.Q, sp, cache)
            bad = _near_rows(f, g, rows.lb, rows.ub, prune.get(f.name, ("abs",))[0])
            cur = masks[f.name]
            if (bad & ~cur).any():
                grow = True
                log.info("active set: %d violated rows of %s added", int((bad & ~cur).sum()), f.name)
                masks[f.name] = cur | bad
        if not grow or res.outcome is not BackendOutcome.SOLVED:
            break
        if budget is not None and budget.spent():
            log.info("active set: the budget is spent after round %d", round_ + 1)
            break
        Q_start = res.Q
        log.info("active-set round %d: rows added", round_ + 1)
    if warm and res.duals is not None:
        res.keyed_duals = keyed(res.duals, families, plan, res.Q, sp, cache)
    return res, report
