"""The multipliers of a solve, carried to the next one (a true warm start of IPOPT).

A back-end's solver sees only some rows of each family (the active set's masks) in an order of its own
(the lifted NLP puts the linear rows first). :class:`Duals` holds the constraint multipliers ``lam_g``
per family over the family's FULL rows (``(indices, values)``: the rows the solver had) and the bound
multipliers ``lam_x`` per knot and joint, so that they survive a change of masks (the active set's next
round). :func:`keyed` names every row by what it constrains — the demonstration frame of its knot, its
item (joint, sphere, axis), the object it keeps clear of, and its rank among rows with the same names —
and :func:`unkeyed` reads such keys back on another plan's families: the multipliers follow the knots
onto a refined plan the way the primal is interpolated onto it (rows of the knots the refinement added,
and of rows the previous solver did not see, start at zero).

Signs are CasADi's: ``lam_g`` is positive where a row presses on its upper bound, negative at its lower.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.transfer.family import Family, NumericCache, evaluate_numeric

if TYPE_CHECKING:
    from tbbf_planner.transfer.kinematics import SymbolicPanda
    from tbbf_planner.transfer.retarget import Plan

__all__ = ["Duals", "KeyedDuals", "from_solver", "keyed", "to_solver", "unkeyed"]


@dataclass
class Duals:
    """Multipliers of one solve: ``lam_g`` family name -> ``(full row indices, values)``; ``lam_x``
    ``(N, 7)`` (the joint bounds' multipliers; zeros where none was returned)."""

    lam_g: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    lam_x: np.ndarray | None = None

    def norm_inf(self) -> float:
        """The largest multiplier in magnitude (0 without any)."""
        vals = [np.abs(v).max(initial=0.0) for _, v in self.lam_g.values()]
        if self.lam_x is not None:
            vals.append(float(np.abs(self.lam_x).max(initial=0.0)))
        return float(max(vals, default=0.0))


@dataclass
class KeyedDuals:
    """:class:`Duals` keyed by what each row constrains (see the module docstring): ``lam_g`` family name
    -> {row key: value}; ``lam_x`` {(demonstration frame, joint): value}."""

    lam_g: dict[str, dict[tuple, float]] = field(default_factory=dict)
    lam_x: dict[tuple[int, int], float] = field(default_factory=dict)


def to_solver(duals: Duals | None, ids: list[tuple[str, np.ndarray]]) -> np.ndarray | None:
    """``lam_g0`` in the solver's row order: block by block of ``ids`` (``(family name, full row
    indices)``, :func:`~tbbf_planner.transfer.backends.family_rows`), the value ``duals`` holds for each
    full row, 0 where it holds none (``None`` without ``duals``)."""
    if duals is None:
        return None
    out = []
    for name, idx in ids:
        lam = np.zeros(len(idx))
        have = duals.lam_g.get(name)
        if have is not None and have[0].size:
            order = np.argsort(have[0])
            src, val = have[0][order], have[1][order]
            pos = np.clip(np.searchsorted(src, idx), 0, src.size - 1)
            hit = src[pos] == idx
            lam[hit] = val[pos[hit]]
        out.append(lam)
    return np.concatenate(out) if out else np.zeros(0)


def from_solver(lam_g: np.ndarray, ids: list[tuple[str, np.ndarray]], lam_x: np.ndarray | None,
                n: int) -> Duals:
    """The solver's multipliers (its row order, ``ids`` as in :func:`to_solver`) per family's full rows."""
    lam_g = np.asarray(lam_g, float).ravel()
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    at = 0
    for name, idx in ids:
        m = len(idx)
        vals = lam_g[at:at + m]
        at += m
        if name in out:  # a family in two blocks (not made today; kept whole if it were)
            vals = np.r_[out[name][1], vals]
            idx = np.r_[out[name][0], idx]
        out[name] = (np.asarray(idx, int), np.array(vals))
    lx = None if lam_x is None else np.asarray(lam_x, float).reshape(n, 7)
    return Duals(out, lx)


def _row_keys(family: Family, plan: Plan, Q: np.ndarray, sp: SymbolicPanda,
              cache: NumericCache | None) -> list[tuple]:
    """One key per full row of ``family`` at ``Q``: (frame of its knot, item, the object it clears, rank
    among the rows with the same three). Built array-wise (a clearance family has tens of thousands of
    rows, and the keys are made for every solve that carries multipliers)."""
    _, rows = evaluate_numeric(family, Q, sp, cache)
    n = int(rows.lb.size)
    if n == 0:
        return []
    fr = np.asarray(plan.frames, int)[np.asarray(rows.knot, int)]
    it = np.asarray(rows.item, int)
    if rows.other is None:
        other: list = [None] * n
        code = np.zeros(n, int)
    else:
        other = [None if o is None else str(o) for o in rows.other]
        names: dict = {}
        code = np.fromiter((names.setdefault(o, len(names)) for o in other), int, n)
    return list(zip(fr.tolist(), it.tolist(), other, _ranks(fr, it, code).tolist()))


def _ranks(*cols: np.ndarray) -> np.ndarray:
    """Per row, how many earlier rows have the same values in every one of ``cols`` (equal-length int
    arrays): 0 for the first of its kind, 1 for the second, ..."""
    n = cols[0].size
    pos = np.arange(n)
    order = np.lexsort((pos,) + tuple(reversed(cols)))  # by the columns, then by row: stable within a kind
    s = np.stack([c[order] for c in cols], axis=1)
    new = np.r_[True, (np.diff(s, axis=0) != 0).any(axis=1)]
    start = np.maximum.accumulate(np.where(new, pos, 0))
    out = np.empty(n, int)
    out[order] = pos - start
    return out


def keyed(duals: Duals, families: list[Family], plan: Plan, Q: np.ndarray, sp: SymbolicPanda,
          cache: NumericCache | None = None) -> KeyedDuals:
    """``duals`` of a solve of ``plan`` ended at ``Q (N, 7)``, keyed by what each row constrains (the
    zero multipliers are left out: a missing key reads as zero)."""
    out = KeyedDuals()
    by_name = {f.name: f for f in families}
    for name, (idx, vals) in duals.lam_g.items():
        f = by_name.get(name)
        if f is None or not np.any(vals):
            continue
        keys = _row_keys(f, plan, Q, sp, cache)
        idx, vals = np.asarray(idx, int), np.asarray(vals, float)
        sel = np.flatnonzero((vals != 0.0) & (idx < len(keys)))
        out.lam_g[name] = {keys[i]: v for i, v in zip(idx[sel].tolist(), vals[sel].tolist())}
    if duals.lam_x is not None:
        frames = np.asarray(plan.frames, int)
        for k, j in zip(*np.nonzero(duals.lam_x)):
            out.lam_x[(int(frames[k]), int(j))] = float(duals.lam_x[k, j])
    return out


def unkeyed(kd: KeyedDuals | None, families: list[Family], plan: Plan, Q: np.ndarray, sp: SymbolicPanda,
            cache: NumericCache | None = None) -> Duals | None:
    """The keyed multipliers ``kd`` read on ``plan``'s ``families`` at ``Q (N, 7)``: every full row of a
    family ``kd`` has a value for (zeros elsewhere), and ``lam_x`` per knot and joint (``None`` without
    ``kd``)."""
    if kd is None:
        return None
    out = Duals(lam_x=np.zeros((plan.n, 7)))
    for f in families:
        have = kd.lam_g.get(f.name)
        if not have:
            continue
        keys = _row_keys(f, plan, Q, sp, cache)
        vals = np.fromiter(map(have.get, keys, itertools.repeat(0.0)), float, len(keys))
        out.lam_g[f.name] = (np.arange(vals.size), vals)
    frames = np.asarray(plan.frames, int)
    for (fr, j), v in kd.lam_x.items():
        k = np.searchsorted(frames, fr)
        if k < frames.size and frames[k] == fr:
            out.lam_x[k, j] = v
    return out
