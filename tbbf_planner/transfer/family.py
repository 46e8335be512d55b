"""The constraint family interface: a small class with ONE evaluation hook, shared by the optimiser and
the report, and its numeric evaluation.

A family's :meth:`Family.evaluate` maps the knot configurations ``Q (7, N)`` rad — a CasADi ``MX``
expression inside a back-end, or numbers for the report — to :class:`Rows` ``g`` with bounds
``lb <= g <= ub`` and the knot each row belongs to. :meth:`Family.measure` turns the rows into the
family's physical unit (violation > 0 means violated, margin the distance to the nearest bound). Nothing
else decides what is optimised or reported, so the two cannot drift apart.

What the rest of the transfer needs to know about a family is a class attribute of it, not a table keyed
by its name: its ``unit``, how each back-end expresses it (``formulation``), how the active set prunes
its rows (``prune``, ``row_mask``), which diagnosis group relaxes it (``diagnosis_group``) and whether
its bounds depend on the knots' timing (``timing_dependent``).

This module imports casadi only when it evaluates (the report's reader stays light).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from tbbf_planner.transfer.kinematics import SymbolicPanda

__all__ = ["INF", "Family", "NumericCache", "Rows", "evaluate_numeric", "no_rows"]

#: the bound that stands for "none" (IPOPT's infinity is 1e19)
INF = 1e20


def _ca():
    """casadi, imported on first use (see the module docstring)."""
    import casadi as ca

    return ca


@dataclass
class Rows:
    """Evaluated rows of one family: ``g (m,)`` (CasADi or numpy), ``lb, ub (m,)``, ``knot (m,)`` int,
    ``item (m,)`` int (joint, sphere or axis index, for 'where'), and for a clearance family ``other (m,)``
    the object each row keeps the sphere from (``None`` otherwise)."""

    g: Any
    lb: np.ndarray
    ub: np.ndarray
    knot: np.ndarray
    item: np.ndarray
    other: np.ndarray | None = None


def no_rows() -> Rows:
    """The rows of a family with nothing to constrain (no knots of its kind in the plan)."""
    return Rows(_ca().DM.zeros(0, 1), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros(0, int))


class Family:
    """A constraint family. Subclasses set the class attributes below and implement :meth:`evaluate`."""

    name: ClassVar[str] = "family"
    unit: ClassVar[str] = "-"
    #: rows linear in Q (the Drake back-end passes them as linear constraints)
    linear: ClassVar[bool] = False
    #: satisfied when violation <= this (in ``unit``); solver tolerances leave tiny overshoots
    report_tol: float = 1e-6
    #: per back-end name (``"casadi"``, ``"drake"``), how it expresses the family (the report's
    #: ``meta["formulation"]``)
    formulation: ClassVar[Mapping[str, str]] = {}
    #: per back-end name, how the active set prunes the rows a solver receives: ``(kind, near)``, the rows
    #: whose margin at the warm start is below ``near`` in the family's unit (``"abs"``), below
    #: ``(1 - near)`` of half the bounds' span (``"rel"``), or whose value is below the family's
    #: ``clearance + near`` (``"distance"``); a back-end not listed gets every row
    prune: ClassVar[Mapping[str, tuple[str, float]]] = {}
    #: how :meth:`evaluate` takes a solver's row mask: ``None``, every row is computed and the back-end
    #: selects; ``"knots"``, ``active`` is a knot mask (the rows of the knots with an active row);
    #: ``"rows"``, ``active`` masks the rows themselves (a solver's expression graph holds no others)
    row_mask: ClassVar[str | None] = None
    #: the diagnosis relaxes the families of one group together (a pose out of reach violates all four
    #: pose families)
    diagnosis_group: ClassVar[str] = ""
    #: the bounds depend on the knots' timing (joint speeds and accelerations at the demonstration's
    #: timing): a retimed trajectory is checked against them by the retiming, not by this report
    timing_dependent: ClassVar[bool] = False

    def evaluate(self, Q, sp: SymbolicPanda, active: np.ndarray | None = None) -> Rows:  # pragma: no cover
        """Rows of this family for knot configurations ``Q (7, N)`` (CasADi MX/DM); ``sp`` is the
        :class:`tbbf_planner.transfer.kinematics.SymbolicPanda`; ``active`` a solver's mask (families
        with a ``row_mask`` only; None: every row)."""
        raise NotImplementedError

    def measure(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(violation, margin)`` per row in ``unit`` from numeric rows."""
        viol = np.maximum(np.maximum(lb - g, g - ub), 0.0)
        margin = np.minimum(g - lb, ub - g)
        return viol, margin


class NumericCache:
    """Numeric rows of families, computed once per family and configuration.

    The same ``Q`` (by value) is handed to every family as the same ``DM``, so the knots' kinematics
    (:meth:`SymbolicPanda.view`) are computed once for all of them; a family evaluated again at the same
    ``Q`` (the report, then the active-set check) returns its previous rows. Whoever evaluates many
    families at the same configurations owns one (the active-set loop, the report)."""

    def __init__(self) -> None:
        self._q: tuple[Any, Any] | None = None  # (key, DM) of the last Q
        self._rows: dict[int, tuple[Family, Any, np.ndarray, Rows]] = {}  # id(family) -> its last rows

    def _dm(self, Qa: np.ndarray) -> tuple[Any, Any]:
        key = (Qa.shape, Qa.tobytes())
        if self._q is None or self._q[0] != key:
            self._q = (key, _ca().DM(Qa.T))
        return self._q

    def rows(self, family: Family, Q: np.ndarray, sp: SymbolicPanda) -> tuple[np.ndarray, Rows]:
        """Numeric rows of ``family`` at ``Q (N, 7)`` rad: ``(g (m,), rows)``, every row."""
        ca = _ca()
        Qa = np.ascontiguousarray(np.asarray(Q, dtype=float))
        key, Qdm = self._dm(Qa)
        fkey = (key, id(sp))
        hit = self._rows.get(id(family))
        if hit is not None and hit[0] is family and hit[1] == fkey:
            return hit[2], hit[3]
        rows = family.evaluate(Qdm, sp)
        g = np.asarray(rows.g if isinstance(rows.g, np.ndarray) else ca.DM(rows.g), dtype=float).ravel()
        self._rows[id(family)] = (family, fkey, g, rows)
        return g, rows


def evaluate_numeric(family: Family, Q: np.ndarray, sp: SymbolicPanda,
                     cache: NumericCache | None = None) -> tuple[np.ndarray, Rows]:
    """Numeric rows of ``family`` at ``Q (N, 7)`` rad: ``(g (m,), rows)``, every row; with ``cache``,
    computed once per family and configuration (:class:`NumericCache`)."""
    return (cache if cache is not None else NumericCache()).rows(family, Q, sp)
