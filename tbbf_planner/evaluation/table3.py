"""The paper's Table III from several methods run on the same trials: markdown, CSV and a bar chart.

Rows are methods (or oracle rows: any label with its trials' rows); columns are, per scenario, the tasks and
their average. Every cell is ``k/n`` with its Wilson 95 % interval. Each method is compared with the
reference row (``tbbf``) on the trials both ran (paired on the trial seeds): the discordant pairs (reference
succeeded and the method failed, and the other way round) and the exact two-sided McNemar p-value (a
binomial sign test on the discordant pairs).

``tbbf evaluate --methods`` writes it for the methods it ran; ``python -m tbbf_planner.evaluation.table3 -o OUT
DIR ...`` writes it from finished evaluation folders (e.g. the end-to-end row beside the oracle rows of
``--segments oracle`` / ``--poses oracle`` runs on the same seeds), each row labelled by its method and modes,
the first folder the reference.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tbbf_planner.evaluation.tables import wilson_interval

__all__ = ["mcnemar_exact", "table3", "write_table3", "load_evaluation", "main"]

AVERAGE = "average"


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs (1.0 with none)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _key(r: dict[str, Any]) -> tuple[str, str, int]:
    return r["task"], r["scenario"], int(r["seed"])


def table3(results: Mapping[str, Sequence[dict[str, Any]]], *, reference: str = "tbbf") -> list[dict[str, Any]]:
    """One entry per (row label, scenario, task or ``average``): trials, successes, rate, Wilson interval,
    and the paired comparison with ``reference`` (where it is among ``results``) on the shared trials.
    Trials planned but not simulated have no verdict: such a cell is not ``judged`` (no rate, no test)."""
    ref = {_key(r): bool(r["success"]) for r in results.get(reference, [])}
    entries = []
    for label, rows in results.items():
        scenarios = sorted({r["scenario"] for r in rows})
        tasks = sorted({r["task"] for r in rows})
        for sc in scenarios:
            for task in [*tasks, AVERAGE]:
                rs = [r for r in rows if r["scenario"] == sc and (task == AVERAGE or r["task"] == task)]
                if not rs:
                    continue
                k = sum(bool(r["success"]) for r in rs)
                judged = all(r["simulation"] != "skipped" or r.get("failed_stage") for r in rs)
                lo, hi = wilson_interval(k, len(rs)) if judged else (math.nan, math.nan)
                e = {"method": label, "scenario": sc, "task": task, "trials": len(rs), "judged": judged,
                     "success": k, "success_rate": k / len(rs) if judged else math.nan, "ci95_lo": lo, "ci95_hi": hi,
                     "paired_trials": 0, "ref_only": math.nan, "method_only": math.nan, "mcnemar_p": math.nan}
                if ref and label != reference and judged:
                    pairs = [(ref[_key(r)], bool(r["success"])) for r in rs if _key(r) in ref]
                    b = sum(a and not m for a, m in pairs)
                    c = sum(m and not a for a, m in pairs)
                    e.update(paired_trials=len(pairs), ref_only=b, method_only=c,
                             mcnemar_p=mcnemar_exact(b, c) if pairs else math.nan)
                entries.append(e)
    return entries


def _cell(e: dict[str, Any]) -> str:
    if not e["judged"]:
        return f"not simulated ({e['trials']} trials)"
    return (f"{e['success']}/{e['trials']} = {100 * e['success_rate']:.1f} % "
            f"[{100 * e['ci95_lo']:.1f}, {100 * e['ci95_hi']:.1f}]")


def _markdown(entries: Sequence[dict[str, Any]], *, machine: str, modes: str, planned: int, reference: str) -> str:
    lines = ["# Table III: success rate by method and task", "", f"Machine: {machine}.", "",
             f"Modes: {modes}; {planned} trials per method planned. Every method ran the same trials (the same "
             "seeds: the same demonstrations, layouts and lighting) and was judged by the same simulation check. "
             f"Cells: successes/trials = rate [Wilson 95 % interval]. 'vs {reference}': the paired trials where "
             f"only {reference} succeeded / only the method succeeded, and the exact McNemar p-value.", ""]
    for sc in sorted({e["scenario"] for e in entries}):
        es = [e for e in entries if e["scenario"] == sc]
        tasks = [t for t in dict.fromkeys(e["task"] for e in es) if t != AVERAGE] + [AVERAGE]
        head = ["method", *tasks, f"vs {reference} (average)"]
        lines += [f"## Scenario {sc}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for label in dict.fromkeys(e["method"] for e in es):
            cells = {e["task"]: e for e in es if e["method"] == label}
            avg = cells.get(AVERAGE)
            vs = ("–" if avg is None or not avg["paired_trials"] else
                  f"{avg['ref_only']} / {avg['method_only']} of {avg['paired_trials']}, p = {avg['mcnemar_p']:.3g}")
            row = [label, *(_cell(cells[t]) if t in cells else "–" for t in tasks), vs]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def _bar_chart(entries: Sequence[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scenarios = sorted({e["scenario"] for e in entries})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6 * len(scenarios), 3.6), squeeze=False)
    for ax, sc in zip(axes[0], scenarios):
        es = [e for e in entries if e["scenario"] == sc]
        tasks = [t for t in dict.fromkeys(e["task"] for e in es) if t != AVERAGE] + [AVERAGE]
        labels = list(dict.fromkeys(e["method"] for e in es))
        width = 0.8 / max(1, len(labels))
        x = np.arange(len(tasks))
        for j, label in enumerate(labels):
            cells = {e["task"]: e for e in es if e["method"] == label}
            rate = np.array([100 * cells[t]["success_rate"] if t in cells else np.nan for t in tasks])
            lo = np.array([100 * cells[t]["ci95_lo"] if t in cells else np.nan for t in tasks])
            hi = np.array([100 * cells[t]["ci95_hi"] if t in cells else np.nan for t in tasks])
            ax.bar(x + (j - (len(labels) - 1) / 2) * width, rate, width, label=label,
                   yerr=np.clip(np.vstack([rate - lo, hi - rate]), 0, None), capsize=2)
        ax.set_xticks(x, [t.replace("_", "\n") for t in tasks], fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success [%] (Wilson 95 %)")
        ax.set_title(f"scenario {sc}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_table3(results: Mapping[str, Sequence[dict[str, Any]]], out: str | Path, *, planned: int, machine: str,
                 modes: str, reference: str = "tbbf") -> tuple[Path, Path, Path]:
    """Write ``OUT/table3.md``, ``OUT/table3.csv`` (one row per method, scenario and task or average) and
    ``OUT/table3.png`` (the bar chart); returns their paths."""
    from tbbf_planner.io import atomic_write_bytes

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries = table3(results, reference=reference)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["method", "scenario", "task", "trials", "judged", "success", "success_rate",
                                        "ci95_lo", "ci95_hi", "paired_trials", "ref_only", "method_only", "mcnemar_p"])
    w.writeheader()
    w.writerows(entries)
    csv_path = atomic_write_bytes(out / "table3.csv", buf.getvalue().encode())
    md = _markdown(entries, machine=machine, modes=modes, planned=planned, reference=reference)
    md_path = atomic_write_bytes(out / "table3.md", md.encode())
    png = _bar_chart(entries, out / "table3.png")
    return md_path, csv_path, png


def load_evaluation(folder: str | Path) -> tuple[str, list[dict[str, Any]]]:
    """The label (method and modes) and the cached rows of an evaluation folder (``evaluation.json`` and
    ``trials/*.json``, as :func:`~tbbf_planner.evaluation.harness.run_evaluation` writes them)."""
    import json

    from tbbf_planner.errors import ValidationError

    folder = Path(folder)
    cfg_file = folder / "evaluation.json"
    if not cfg_file.is_file():
        raise ValidationError("not an evaluation folder", file=folder, field="evaluation.json",
                              expected="a folder written by tbbf evaluate")
    cfg = json.loads(cfg_file.read_text())
    rows = [json.loads(f.read_text()) for f in sorted((folder / "trials").glob("*.json"))]
    label = (f"{cfg.get('method', 'tbbf')} (segments {cfg.get('segments')}, poses {cfg.get('poses')}"
             + (", bindings oracle" if cfg.get("bindings") == "oracle" else "") + ")")
    return label, rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tbbf_planner.evaluation.table3 -o OUT DIR [DIR ...]``: Table III from evaluation folders."""
    import argparse

    from tbbf_planner.machine import describe_machine

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.evaluation.table3", description=main.__doc__)
    ap.add_argument("folders", nargs="+", help="evaluation folders (the first is the reference row)")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    results: dict[str, list[dict[str, Any]]] = {}
    for f in args.folders:
        label, rows = load_evaluation(f)
        results[label if label not in results else f"{label} [{f}]"] = rows
    ref = next(iter(results))
    seeds = {_key(r) for rows in results.values() for r in rows}
    paths = write_table3(results, args.output, planned=len(seeds), machine=describe_machine(),
                         modes="rows from " + ", ".join(args.folders), reference=ref)
    print(paths[0].read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
