"""The active-set loop: a back-end receives only the rows of some families that lie near their bounds at
the warm start (:attr:`~tbbf_planner.transfer.family.Family.prune`); rows found violated, or close to
their bound, after a solve join the solver's row masks and the solve is repeated from its last iterate.
The report always evaluates every row."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.transfer.backends import BackendOutcome, BackendResult, get_backend
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.constraints import FAMILY_CLASSES
from tbbf_planner.transfer.family import Family, NumericCache, evaluate_numeric
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.report import ConstraintReport, build_report
from tbbf_planner.transfer.retarget import Plan

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["ACTIVE_SET_ROUNDS", "PRUNE", "PRUNE_DRAKE", "couples_spheres", "initial_masks", "prune_table",
           "solve_active_set"]

log = logging.getLogger(__name__)

#: solves at most, each from the last one's iterate with the rows it came near added
ACTIVE_SET_ROUNDS = 4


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


def couples_spheres(families: list[Family], masks: dict[str, np.ndarray] | None) -> bool:
    """Whether a family whose rows couple two spheres (``lifted = False``: the self-clearance) has rows for
    the solver. The CasADi back-end's lifted Hessian holds one block per sphere, not pairs of them, so such a
    solve takes the plain NLP (``formulation: plain``, CasADi's own derivatives); it is rare (an arm
    folding onto itself), and the usual solve stays lifted."""
    for f in families:
        if getattr(f, "lifted", True):
            continue
        m = None if masks is None else masks.get(f.name)
        if m is None or bool(np.any(m)):
            return True
    return False


def _near_rows(f: Family, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, kind: str) -> np.ndarray:
    """The rows violated, or within 10 % (relative pruning) / 5 mm (the others) of their bound."""
    _, margin = f.measure(g, lb, ub)
    if kind == "rel":
        return margin < 0.1 * 0.5 * np.minimum(ub - lb, 1e19)
    return margin < 0.005


def solve_active_set(problem: TransferProblem, plan: Plan, families: list[Family], sp: SymbolicPanda,
                     Q0: np.ndarray, backend_name: str, options: dict, budget: Budget | None = None
                     ) -> tuple[BackendResult, ConstraintReport]:
    """Solve with the back-end ``backend_name`` from ``Q0`` on the pruned rows, adding the rows a solve
    comes near and solving again (at most :data:`ACTIVE_SET_ROUNDS` times, while the back-end solves and,
    with a ``budget``, while time is left: each solve is given what is left); the last result and its
    report (every row)."""
    be = get_backend(backend_name)
    prune = prune_table(backend_name)
    cache = NumericCache()
    masks = initial_masks(families, Q0, sp, prune, cache)
    Q_start = Q0
    for round_ in range(ACTIVE_SET_ROUNDS):
        opts = dict(options, formulation="plain") if couples_spheres(families, masks) else options
        res = be.solve(families, sp, plan, Q_start, opts, masks, budget=budget)
        report = build_report(problem, plan, families, sp, res.Q, res.expressed, backend_name, cache)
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
            log.info("active set: the time is spent after round %d", round_ + 1)
            break
        Q_start = res.Q
        log.info("active-set round %d: rows added", round_ + 1)
    return res, report
