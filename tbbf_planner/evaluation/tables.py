"""The tables of an evaluation: ``trials.csv`` (one row per trial) and ``summary.md`` (per task x scenario).

Per task and scenario the summary gives the trials, the successes and the success rate with its Wilson
95 % score interval, the blocked layouts, the failures by the stage they were attributed to
(:data:`~tbbf_planner.evaluation.harness.STAGES`, a timeout or a crashed trial under its stage too), the
transfer's solve time (median, 95th percentile, maximum, over the trials whose transfer ran) and the
simulation's real-time factor (simulated seconds per wall-clock second; median). Trials that were not
simulated get no verdict of success: their rate is shown as "not simulated".
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["wilson_interval", "summarise", "write_tables", "TRIAL_COLUMNS"]

#: the columns of ``trials.csv``, in order
TRIAL_COLUMNS = ("method", "task", "scenario", "seed", "demo_seed", "layout_seed", "lighting_seed", "segments",
                 "poses", "layouts", "bindings", "success", "verdict", "failed_stage", "failure", "blocked",
                 "blocked_by", "transfer", "timing", "simulation", "failed_criteria", "limit_violations",
                 "segment_frame_accuracy", "seg_boundary_err_mean", "seg_boundary_err_max", "wrong_bindings",
                 "wrong_binding_list", "n_segments", "solve_s", "retime_s", "sim_wall_s", "sim_cpu_s", "duration_s",
                 "demo_duration_s", "sim_rtf", "sim_rtf_cpu", "wall_s", "cpu_s")

#: the failure columns of the summary, in pipeline order
FAILURE_STAGES = ("demonstration", "layout", "segmentation", "registration", "transfer", "timing", "simulation")


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``k / n`` (default 95 %); (nan, nan) for n = 0."""
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} successes of n = {n}")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _stats(xs: Sequence[float]) -> tuple[float, float, float]:
    import numpy as np

    v = np.asarray([x for x in xs if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max())


def summarise(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per (task, scenario) of ``rows`` (sorted), plus an ``all`` row per scenario."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["scenario"]), []).append(r)
        groups.setdefault(("all", r["scenario"]), []).append(r)
    out = []
    for (task, scenario), rs in sorted(groups.items(), key=lambda kv: (kv[0][0] == "all", kv[0])):
        simulated = [r for r in rs if r["simulation"] != "skipped" or r["failed_stage"]]
        ok = sum(bool(r["success"]) for r in rs)
        lo, hi = wilson_interval(ok, len(rs))
        med, p95, mx = _stats([r["solve_s"] for r in rs])
        rtf = _stats([r["sim_rtf"] for r in rs])[0]
        rtf_cpu = _stats([r["duration_s"] / r["sim_cpu_s"] for r in rs if r.get("sim_cpu_s", 0) > 0])[0]
        cpu = _stats([r.get("cpu_s", math.nan) for r in rs])[0]
        row = {"task": task, "scenario": scenario, "trials": len(rs), "success": ok,
               "success_rate": ok / len(rs), "ci95_lo": lo, "ci95_hi": hi,
               "all_judged": len(simulated) == len(rs), "blocked": sum(bool(r["blocked"]) for r in rs)}
        for st in FAILURE_STAGES:
            row[f"fail_{st}"] = sum(r["failed_stage"] == st and not (st == "transfer" and r["blocked"]) for r in rs)
        row.update(timeouts=sum(r["verdict"] == "timeout" for r in rs), errors=sum(r["verdict"] == "error" for r in rs),
                   solve_median_s=med, solve_p95_s=p95, solve_max_s=mx, sim_rtf_median=rtf,
                   sim_rtf_cpu_median=rtf_cpu, trial_cpu_median_s=cpu)
        out.append(row)
    return out


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.2f}"
    return str(v)


def _markdown(summary: Sequence[dict], *, title: str, machine: str, notes: Sequence[str]) -> str:
    head = ["task", "scenario", "trials", "success [95 % CI]", "blocked"] + \
           [st for st in FAILURE_STAGES] + ["timeouts", "solve median / p95 / max [s]", "sim RTF wall / CPU (median)",
                                            "trial CPU (median) [s]"]
    lines = [f"# {title}", "", f"Machine: {machine}.", "", *notes, "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summary:
        rate = (f"{s['success']}/{s['trials']} = {100 * s['success_rate']:.1f} % "
                f"[{100 * s['ci95_lo']:.1f}, {100 * s['ci95_hi']:.1f}]") if s["all_judged"] else "not simulated"
        cells = [s["task"], s["scenario"], s["trials"], rate, s["blocked"]] + \
                [s[f"fail_{st}"] for st in FAILURE_STAGES] + \
                [s["timeouts"], f"{_cell(s['solve_median_s'])} / {_cell(s['solve_p95_s'])} / {_cell(s['solve_max_s'])}",
                 f"{_cell(s['sim_rtf_median'])} / {_cell(s['sim_rtf_cpu_median'])}",
                 _cell(s["trial_cpu_median_s"])]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(rows: Sequence[dict[str, Any]], out: str | Path, *, planned: int, config: dict[str, Any],
                 machine: str | None = None) -> tuple[Path, Path]:
    """Write ``OUT/trials.csv`` (:data:`TRIAL_COLUMNS`, then any ``reg_*`` columns of the registration) and
    ``OUT/summary.md`` from the rows done so far (``planned``: how many
    trials the evaluation has); returns their paths."""
    from tbbf_planner.io import atomic_write_bytes
    from tbbf_planner.machine import describe_machine

    out = Path(out)
    buf = io.StringIO()
    extra = sorted({c for r in rows for c in r if c.startswith("reg_")})  # the registration's, where it ran
    w = csv.DictWriter(buf, fieldnames=[*TRIAL_COLUMNS, *extra], extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    csv_path = atomic_write_bytes(out / "trials.csv", buf.getvalue().encode())
    summary = summarise(rows)
    notes = [f"Method: {config.get('method', 'tbbf')}. Modes: segments {config.get('segments')}, "
             f"poses {config.get('poses')}, layouts "
             f"{config.get('layouts')}; {'simulated' if config.get('simulate', True) else 'not simulated'}; "
             f"caps per trial: {config.get('cpu_cap_s')} s CPU, {config.get('cap_s')} s wall-clock. "
             f"{len(rows)} of {planned} trials done.",
             "Every trial draws its own demonstration (generator seed), layout and lighting from its trial "
             "seed (trials.csv has each). A failure is counted under the first stage that failed; a layout "
             "the planner reports blocked is counted under 'blocked', not 'transfer'; a timeout is counted "
             "under its stage too. Success rate with the Wilson 95 % interval; solve time over the trials "
             "whose transfer ran (wall-clock, the whole solve call with any diagnosis); sim RTF = simulated s per "
             "wall-clock s and per CPU s of the simulation loop; trial CPU = the trial process's CPU time."]
    md = _markdown(summary, title="Evaluation on fresh demonstrations", machine=machine or describe_machine(),
                   notes=notes)
    md_path = atomic_write_bytes(out / "summary.md", md.encode())
    return csv_path, md_path
