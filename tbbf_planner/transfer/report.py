"""The constraint report: per therblig segment and per constraint family, the worst violation with its
unit, where (knot, demonstration frame and time, item), satisfied or not, and the margin.

Built by evaluating the SAME family objects the optimiser used (:mod:`tbbf_planner.transfer.constraints`)
at the solution. ``report.json`` holds it; :func:`print_report` shows a result folder as a table.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich.table import Table

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.family import Family, NumericCache, evaluate_numeric

if TYPE_CHECKING:
    from rich.console import Console

    from tbbf_planner.transfer.kinematics import SymbolicPanda
    from tbbf_planner.transfer.problem import TransferProblem
    from tbbf_planner.transfer.retarget import Plan

__all__ = ["ReportEntry", "ConstraintReport", "build_report", "print_report", "with_between_knot_clearance"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReportEntry:
    """One (segment, family) cell. ``worst_violation`` >= 0 in ``unit`` (0 if satisfied); ``margin`` the
    smallest distance to a bound (negative when violated); ``knot``/``frame``/``t_demo`` where the worst
    row is; ``item`` the joint / sphere index; ``against`` the object a clearance row keeps the sphere from;
    ``expressed`` whether the back-end optimised the family."""

    segment: int
    therblig: str
    object: str | None
    family: str
    unit: str
    rows: int
    worst_violation: float
    margin: float
    satisfied: bool
    knot: int
    frame: int
    t_demo: float
    item: int
    expressed: bool
    against: str | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class ConstraintReport:
    """All entries of a solve, and the back-end that produced the evaluated path."""

    entries: tuple[ReportEntry, ...]
    backend: str
    not_expressed: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    @property
    def satisfied(self) -> bool:
        return all(e.satisfied for e in self.entries)

    def violated_segments(self) -> list[dict]:
        seen: dict[int, dict] = {}
        for e in self.entries:
            if not e.satisfied:
                d = seen.setdefault(e.segment, {"index": e.segment, "therblig": e.therblig, "object": e.object,
                                                "families": []})
                d["families"].append(e.family)
        return list(seen.values())

    def violated_families(self) -> list[str]:
        out: list[str] = []
        for e in self.entries:
            if not e.satisfied and e.family not in out:
                out.append(e.family)
        return out

    def worst(self, family: str) -> float:
        """Worst violation of ``family`` over all segments (0 if none)."""
        v = [e.worst_violation for e in self.entries if e.family == family]
        return max(v) if v else 0.0

    def min_margin(self, family: str) -> float:
        v = [e.margin for e in self.entries if e.family == family]
        return min(v) if v else float("inf")

    def to_dict(self) -> dict:
        return {"backend": self.backend, "satisfied": self.satisfied, "not_expressed": list(self.not_expressed),
                "entries": [e.to_dict() for e in self.entries], "meta": self.meta}

    @classmethod
    def from_dict(cls, d: dict) -> ConstraintReport:
        return cls(tuple(ReportEntry(**e) for e in d["entries"]), d["backend"], tuple(d.get("not_expressed", ())),
                   d.get("meta", {}))


def build_report(problem: TransferProblem, plan: Plan, families: list[Family], sp: SymbolicPanda, Q: np.ndarray,
                 expressed: dict[str, bool], backend: str, cache: NumericCache | None = None) -> ConstraintReport:
    """Evaluate every family at ``Q (N, 7)`` (through ``cache``, if given) and summarise per segment; the
    report's ``meta["formulation"]`` says how ``backend`` expressed each family
    (:attr:`Family.formulation`)."""
    cache = NumericCache() if cache is None else cache
    entries = []
    for f in families:
        g, rows = evaluate_numeric(f, Q, sp, cache)
        if g.size == 0:
            continue
        viol, margin = f.measure(g, rows.lb, rows.ub)
        seg_of_row = plan.seg[rows.knot]
        for i, s in enumerate(plan.segments):
            m = np.flatnonzero(seg_of_row == i)
            if m.size == 0:
                continue
            j = m[int(np.argmin(margin[m]))]
            k = int(rows.knot[j])
            wv = float(viol[m].max())
            entries.append(ReportEntry(
                segment=i, therblig=s.therblig.code, object=s.obj, family=f.name, unit=f.unit, rows=int(m.size),
                worst_violation=wv, margin=float(margin[j]), satisfied=bool(wv <= f.report_tol), knot=k,
                frame=int(plan.frames[k]), t_demo=float(plan.t[k]), item=int(rows.item[j]),
                expressed=bool(expressed.get(f.name, False)),
                against=str(rows.other[j]) if rows.other is not None else None))
    not_expr = tuple(f.name for f in families if not expressed.get(f.name, False))
    meta = {"formulation": {f.name: (f.formulation.get(backend, "?") if expressed.get(f.name, False)
                                     else "not optimised") for f in families}}
    return ConstraintReport(tuple(entries), backend, not_expr, meta)


#: The report-only family of the path BETWEEN the knots (see :func:`with_between_knot_clearance`)
BETWEEN_KNOTS = "between_knot_clearance"


def with_between_knot_clearance(report: ConstraintReport, plan: Plan, gaps: np.ndarray) -> ConstraintReport:
    """``report`` with the ``between_knot_clearance`` entries: per Transport segment, the smallest
    clearance of the collision model (arm spheres, held object) from the table and the other objects
    along the joint-space chords between its knots (``gaps`` (N - 1,) m per interval, as
    :func:`~tbbf_planner.transfer.constraints.interval_clearance` gives them: the knots' own rows, less
    their lower bound, plus the clearance). Bound 0: no sphere inside an object or the table. Both
    back-ends enforce it the same way, by knot refinement: the clearance families bound the knots, and
    the transfer adds knots where a chord comes closer than half the clearance and solves again
    (:func:`~tbbf_planner.transfer.refine.refine_knots`); a path that still cuts an object between
    two knots is not a solution."""
    gaps = np.asarray(gaps, float)
    entries = list(report.entries)
    seg = plan.seg[:-1] if gaps.size else np.zeros(0, int)
    for i, s in enumerate(plan.segments):
        m = np.flatnonzero((seg == i) & np.isfinite(gaps))
        if m.size == 0:
            continue
        k = int(m[int(np.argmin(gaps[m]))])
        g = float(gaps[k])
        entries.append(ReportEntry(
            segment=i, therblig=s.therblig.code, object=s.obj, family=BETWEEN_KNOTS, unit="m", rows=int(m.size),
            worst_violation=max(-g, 0.0), margin=g, satisfied=g >= 0.0, knot=k, frame=int(plan.frames[k]),
            t_demo=float(plan.t[k]), item=-1, expressed=True))
    meta = dict(report.meta)
    meta["formulation"] = dict(meta.get("formulation", {}), **{
        BETWEEN_KNOTS: "knot refinement: a knot tied to the chord where it comes closer than half the clearance"})
    return ConstraintReport(tuple(entries), report.backend, report.not_expressed, meta)


def print_report(out_dir: Path, console: Console) -> None:
    """Print ``out_dir/report.json`` (and the status from ``result.json``) as a rich table."""
    out_dir = Path(out_dir)
    rp, rs = out_dir / "report.json", out_dir / "result.json"
    if not rs.is_file():
        raise ValidationError("not a transfer result folder", file=out_dir,
                              expected="a folder written by 'tbbf solve' (result.json, report.json)")
    result = json.loads(rs.read_text())
    st = result.get("stats", {})
    colour = "green" if result.get("status") == "solved" else "red"
    console.print(f"[bold {colour}]{result.get('status', '?').upper()}[/]  {result.get('message', '')}")
    if st:
        console.print(f"back-end {st.get('backend')}: {st.get('knots')} knots, {st.get('keyframes')} keyframes, "
                      f"solve {st.get('solve_time_s', float('nan')):.3f} s (build {st.get('build_time_s', float('nan')):.3f} s, "
                      f"warm start {st.get('warm_start_time_s', float('nan')):.3f} s), {st.get('iterations')} iterations")
    if not rp.is_file():
        return
    rep = ConstraintReport.from_dict(json.loads(rp.read_text()))
    table = Table(title=f"constraint report ({rep.backend})")
    for col in ("seg", "therblig", "object", "family", "worst violation", "margin", "where (knot/frame/t)", "ok"):
        table.add_column(col)
    for e in rep.entries:
        mark = "[green]yes[/]" if e.satisfied else "[red]NO[/]"
        if not e.expressed:
            mark += " [yellow](not optimised)[/]"
        table.add_row(str(e.segment), e.therblig, e.object or "", e.family, f"{e.worst_violation:.3g} {e.unit}",
                      f"{e.margin:.3g} {e.unit}", f"{e.knot}/{e.frame}/{e.t_demo:.1f}s"
                      + (f" vs {e.against}" if e.against else ""), mark)
    console.print(table)
    form = rep.meta.get("formulation", {})
    notes = {k: v for k, v in form.items() if v.startswith("NOT")}  # substitutes for a native constraint
    for k, v in notes.items():
        console.print(f"[yellow]{k} ({rep.backend}):[/] {v}")
    if rep.not_expressed:
        console.print(f"[yellow]not expressed by the {rep.backend} back-end (checked here only):[/] "
                      + ", ".join(rep.not_expressed))
    blk = result.get("blocking") or {}
    if blk.get("segments"):
        console.print("[red]blocking:[/] " + "; ".join(
            f"segment {s['index']} {s['therblig']}({s['object'] or '-'}): {', '.join(s['families'])}"
            for s in blk["segments"]))
    for b in blk.get("blocked_objects") or []:
        turns = ", ".join(
            f"{t['turn_rad']:+.2f} rad: " + (f"{1e3 * t['hand_margin_m']:+.1f} mm from {t['against']}"
                                             if t.get("trackable") else "out of reach")
            for t in b.get("turns", []))
        console.print(f"[red]layout blocks {b['object']}:[/] the hand at its keyframes is "
                      f"{-1e3 * b['hand_margin_m']:.1f} mm short of its clearance from {b['against']} "
                      f"whichever way round ({turns})")
