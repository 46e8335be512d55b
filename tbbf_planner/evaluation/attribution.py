"""Failure attribution by oracle substitution, and the failure table in the paper's categories.

A failed trial whose modes use a predicted module (``segments = predict``: the MGSF segmentation;
``poses = registered``: the registration of the new image) is run again, from the same seeds, once per such
module with that one module's output replaced by the ground truth the generator knows (``segments ->
oracle``, ``poses -> oracle``; and, for predicted segments, ``bindings -> oracle``: the same predicted
segments bound to the true objects, which tests the context matching alone). A module is the cause when
its substitution makes the trial succeed (in an evaluation without simulation: plan and retime with no
stage failing); where
several would each rescue it, the first in pipeline order (:data:`SUBSTITUTIONS`) is named and all are
listed (``rescued_by``). Where none rescues it (or no module was predicted), the first stage that failed
stands (:func:`~tbbf_planner.evaluation.harness.attribute`).

Causes map to the paper's categories (:data:`CATEGORIES`): therblig segmentation, action registration,
context matching (binding), trajectory planning (a blocked layout included, marked as such), and others
(timing, simulation, demonstration, layout). Every failed trial keeps its evidence: the segmentation's
frame accuracy and keyframe boundary errors against the labels, the registration's pose errors (the
``reg_*`` columns where the trial registered its poses), the transfer's status and blocking objects, the
failed criteria.

The re-runs are evaluations of their own, cached under ``OUT/attribution/<module>/`` (a rerun resumes).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["SUBSTITUTIONS", "CATEGORIES", "CATEGORY_ORDER", "is_failure", "attribute_failures",
           "failure_table", "write_failures"]

#: (module, the configuration field it reads, the predicted mode, the ground-truth mode), in pipeline order
SUBSTITUTIONS = (("segmentation", "segments", "predict", "oracle"), ("registration", "poses", "registered", "oracle"),
                 ("binding", "bindings", "rule", "oracle"))

#: the paper's failure categories, by the module or stage named as the cause
CATEGORIES = {"segmentation": "therblig segmentation", "registration": "action registration",
              "binding": "context matching", "transfer": "trajectory planning", "timing": "others",
              "simulation": "others", "demonstration": "others", "layout": "others"}
CATEGORY_ORDER = ("therblig segmentation", "action registration", "context matching", "trajectory planning",
                  "others")

#: the per-trial columns of ``failed_trials.csv``
FAILED_COLUMNS = ("method", "task", "scenario", "seed", "cause", "category", "rescued_by", "tried", "failed_stage",
                  "verdict", "failure", "blocked", "segment_frame_accuracy", "seg_boundary_err_mean",
                  "seg_boundary_err_max", "wrong_bindings", "wrong_binding_list", "transfer", "timing", "simulation",
                  "failed_criteria")


def is_failure(row: dict[str, Any]) -> bool:
    """A judged trial that did not succeed (a trial planned but not simulated is neither)."""
    return not row["success"] and bool(row.get("failed_stage"))


def _rescued(row: dict[str, Any], config) -> bool:
    """A substituted re-run that succeeded (in an evaluation that does not simulate: that planned and
    retimed with no stage failing, the most such an evaluation judges)."""
    return bool(row["success"]) or (not config.simulate and not row.get("failed_stage"))


def _substitutions(config) -> list[tuple[str, dict[str, str]]]:
    return [(module, {field: oracle}) for module, field, predicted, oracle in SUBSTITUTIONS
            if getattr(config, field) == predicted and (module != "binding" or config.segments == "predict")]


def attribute_failures(trials: Sequence, config, out: str | Path, rows: Sequence[dict[str, Any]], *,
                       runner: Callable | None = None, workers: int = 1, ray: bool | str = False,
                       progress: Callable | None = None) -> list[dict[str, Any]]:
    """One attribution row per failed trial of ``rows`` (``trials``: the evaluation's, ``config`` its
    :class:`~tbbf_planner.evaluation.harness.EvaluationConfig`): the cause, its category, the modules whose
    ground truth rescues the trial, and the evidence. The substituted re-runs go to
    ``OUT/attribution/<module>/`` through :func:`~tbbf_planner.evaluation.harness.run_evaluation` (same
    ``runner``, ``workers`` and ``ray``); ``progress(module, done, total, row)`` follows them."""
    from tbbf_planner.evaluation.harness import run_evaluation

    by_key = {t.key: t for t in trials}
    failed = [r for r in rows if is_failure(r)]
    keys = [f"{r['task']}_{r['scenario']}_{int(r['seed']):06d}" for r in failed]
    redo = [by_key[k] for k in keys if k in by_key]
    rescued: dict[str, list[str]] = {k: [] for k in keys}
    tried = [module for module, _ in _substitutions(config)]
    for module, changes in _substitutions(config):
        if not redo:
            break
        cb = (lambda d, n, r, m=module: progress(m, d, n, r)) if progress else None
        sub_rows = run_evaluation(redo, config.replace(**changes), Path(out) / "attribution" / module,
                                  runner=runner, workers=workers, ray=ray, progress=cb)
        for r in sub_rows:
            key = f"{r['task']}_{r['scenario']}_{int(r['seed']):06d}"
            if _rescued(r, config) and key in rescued:
                rescued[key].append(module)
    result = []
    for key, r in zip(keys, failed):
        saviours = rescued[key]
        cause = saviours[0] if saviours else r["failed_stage"]
        result.append({**{c: r.get(c, "") for c in FAILED_COLUMNS if c in r}, "cause": cause,
                       "category": CATEGORIES.get(cause, "others"), "rescued_by": ";".join(saviours),
                       "tried": ";".join(tried),
                       **{c: v for c, v in r.items() if c.startswith("reg_")}})
    return result


def failure_table(failures: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's failure table: per category, the failures per scenario and in all, and their share of
    all failures; ``rows`` (every trial) gives the trial counts."""
    scenarios = sorted({r["scenario"] for r in rows})
    n_fail = len(failures)
    table = []
    for cat in CATEGORY_ORDER:
        fs = [f for f in failures if f["category"] == cat]
        entry = {"category": cat, **{f"failures_{s}": sum(f["scenario"] == s for f in fs) for s in scenarios},
                 "failures": len(fs), "share_of_failures": len(fs) / n_fail if n_fail else math.nan,
                 "of_which_blocked": sum(bool(f.get("blocked")) for f in fs)}
        table.append(entry)
    table.append({"category": "all failures", **{f"failures_{s}": sum(f["scenario"] == s for f in failures)
                                                 for s in scenarios},
                  "failures": n_fail, "share_of_failures": 1.0 if n_fail else math.nan,
                  "of_which_blocked": sum(bool(f.get("blocked")) for f in failures)})
    table.append({"category": "trials", **{f"failures_{s}": sum(r["scenario"] == s for r in rows) for s in scenarios},
                  "failures": len(rows), "share_of_failures": math.nan, "of_which_blocked": math.nan})
    return table


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.2f}"
    return str(v)


def write_failures(failures: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]], out: str | Path, *,
                   machine: str, modes: str) -> tuple[Path, Path, Path]:
    """Write ``OUT/failures.csv`` (the failure table), ``OUT/failed_trials.csv`` (one row per failed trial
    with its evidence) and ``OUT/failures.md`` (both); returns the three paths."""
    from tbbf_planner.io import atomic_write_bytes

    out = Path(out)
    table = failure_table(failures, rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(table[0]))
    w.writeheader()
    w.writerows(table)
    table_path = atomic_write_bytes(out / "failures.csv", buf.getvalue().encode())
    reg_cols = sorted({c for f in failures for c in f if c.startswith("reg_")})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=[*FAILED_COLUMNS, *reg_cols], extrasaction="ignore")
    w.writeheader()
    w.writerows(failures)
    trials_path = atomic_write_bytes(out / "failed_trials.csv", buf.getvalue().encode())
    head = list(table[0])
    lines = ["# Failures by module", "", f"Machine: {machine}.", "", f"Modes: {modes}.",
             "A failed trial is re-run with each predicted module's output replaced by the ground truth; the "
             "first module (in pipeline order) whose substitution makes it succeed is its cause, otherwise the "
             "first stage that failed. 'of_which_blocked': layouts the planner reported blocked.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in table:
        cells = [_fmt(e[c]) if c != "share_of_failures" or not isinstance(e[c], float) or math.isnan(e[c])
                 else f"{100 * e[c]:.1f} %" for c in head]
        lines.append("| " + " | ".join(cells) + " |")
    cols = ["task", "scenario", "seed", "cause", "category", "rescued_by", "failed_stage", "segment_frame_accuracy",
            "seg_boundary_err_mean", "seg_boundary_err_max", "wrong_bindings", *reg_cols, "failure"]
    lines += ["", "## Failed trials", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for f in failures:
        lines.append("| " + " | ".join(_fmt(f.get(c, "")).replace("|", "/")[:120] for c in cols) + " |")
    md_path = atomic_write_bytes(out / "failures.md", ("\n".join(lines) + "\n").encode())
    return table_path, trials_path, md_path
