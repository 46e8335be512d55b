"""Table II benchmark: every model × seeds on the same splits, the dataset-size ablation, CPU times and
novel-task generalisation. Resumable: each finished run is a JSON file under ``OUT/runs/`` and is never redone.

    python -m tbbf_planner.segmentation.benchmark --data /work/data/train --novel /work/data/novel --out OUT

Runs are ordered so that a partial benchmark is still a fair one: first every model with seeds
0..K-1 (``--seeds``), then the dataset-size ablation of MGSF, then MGSF's remaining seeds up to
``--mgsf-seeds``. ``--budget-min`` stops STARTING runs after that many minutes (a run in progress
finishes); ``--shard i/k`` lets k single-threaded processes share the run list. ``--report`` only
aggregates what is cached. The training budget (:class:`~tbbf_planner.segmentation.train.TrainConfig`
with ``--epochs``/``--patience``) is identical for every model and is written into the report.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from tbbf_planner.io import atomic_write_bytes

logger = logging.getLogger(__name__)

MAIN_MODELS = ("MGSF+TCN", "MGSF", "GrNT", "Adaptive-DF", "Transformer", "BiLSTM", "TCN", "MS-TCN")
SIZES = (30, 90, 150, 210, 270, 312)
METRIC_COLS = (("bce", "BCE ↓", 4), ("precision_w", "Precision_w", 2), ("recall_w", "Recall_w", 2),
               ("f1_w", "F1_w", 2), ("f1_m", "F1_macro", 2), ("recall_m", "Recall_macro", 2),
               ("kappa", "Kappa", 2), ("edit", "Edit", 2), ("f1_10", "F1@10", 2), ("f1_25", "F1@25", 2),
               ("f1_50", "F1@50", 2))


def _models(args) -> tuple[str, ...]:
    return tuple(m for m in (args.models.split(",") if getattr(args, "models", None) else MAIN_MODELS) if m)


def _run_list(args) -> list[tuple[str, str, int, int]]:
    """(kind, model, size, seed) in priority order; the primary model (``--primary``, the shipped
    default's architecture) gets ``--mgsf-seeds`` seeds and the dataset-size ablation."""
    primary = getattr(args, "primary", "MGSF")
    runs = []
    for seed in range(args.seeds):
        for m in _models(args):
            runs.append(("main", m, 312, seed))
    for seed in range(args.ablation_seeds):
        for n in SIZES:
            if n != 312:
                runs.append(("size", primary, n, seed))
    for seed in range(args.seeds, args.mgsf_seeds):
        runs.append(("main", primary, 312, seed))
    return runs


def _run_path(out: Path, kind, model, size, seed) -> Path:
    return out / "runs" / f"{kind}_{model}_{size}_{seed}.json"


def _inference_ms(model, x: np.ndarray, repeats: int = 10) -> tuple[float, float]:
    """Median ms for the network alone and network + post-processing on one sequence."""
    from tbbf_planner.segmentation.postprocess import clean_labels

    model.predict_proba(x)
    net, full = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        p = model.predict_proba(x)
        t1 = time.perf_counter()
        clean_labels(p, model.grammar)
        t2 = time.perf_counter()
        net.append(t1 - t0)
        full.append(t2 - t0)
    return 1e3 * float(np.median(net)), 1e3 * float(np.median(full))


def run_one(kind, model_name, size, seed, items, novel, cfg, out: Path) -> dict:
    from tbbf_planner.segmentation.data import SplitDataset
    from tbbf_planner.segmentation.evaluate import evaluate_model
    from tbbf_planner.segmentation.models import n_parameters
    from tbbf_planner.segmentation.train import train_model

    data = SplitDataset.from_items(items, seed)
    if size < len(items):
        data = data.subsampled(size, seed)
    res = train_model(data, model_name, seed, cfg)
    test = evaluate_model(res.model, data.test)
    rec = {"kind": kind, "model": model_name, "size": size, "seed": seed, "n_train": len(data.train),
           "n_val": len(data.val), "n_test": len(data.test), "epochs": len(res.history), "best_epoch": res.best_epoch,
           "stopped": res.stopped, "train_time_s": res.train_time_s, "params": n_parameters(res.model.net),
           "test": test.row(), "test_per_task": test.per_task_recall, "test_per_class": test.per_class_recall,
           "test_confusion": test.confusion.tolist()}
    rec["infer_net_ms"], rec["infer_full_ms"] = _inference_ms(res.model, data.test[0].x)
    if novel and kind == "main":
        nov = evaluate_model(res.model, novel)
        rec["novel"] = nov.row()
        rec["novel_per_task"] = nov.per_task_recall
        rec["novel_per_class"] = nov.per_class_recall
    path = _run_path(out, kind, model_name, size, seed)
    atomic_write_bytes(path, json.dumps(rec, indent=1).encode())
    return rec


def _ms(v: list[float], nd: int) -> str:
    if not v:
        return "–"
    if len(v) == 1:
        return f"{v[0]:.{nd}f}"
    return f"{np.mean(v):.{nd}f} ± {np.std(v, ddof=1):.{nd}f}"




def _machine_line() -> str:
    import torch

    from tbbf_planner.machine import describe_machine

    return describe_machine(f"torch {torch.__version__}, 1 torch thread per run, nice 10")


def report(out: Path, args, cfg) -> Path:
    """Aggregate cached runs into ``OUT/benchmark.md`` and ``OUT/runs.csv`` / ``OUT/table.csv``."""
    from tbbf_planner.therbligs import Therblig

    recs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    main = [r for r in recs if r["kind"] == "main"]
    primary = getattr(args, "primary", "MGSF")
    size_recs = [r for r in recs if r["kind"] == "size"] + [r for r in main if r["model"] == primary
                                                             and r["seed"] < args.ablation_seeds]
    lines = ["# Therblig segmentation benchmark (Table II layout)", "",
             f"Machine: {_machine_line()}.", "",
             f"Training budget, identical for every model: {json.dumps(asdict(cfg))} "
             f"(the issue asked for about 2 h on this machine; this benchmark was given {args.budget_min:.0f} min of "
             f"wall-clock for starting runs, with two single-threaded worker processes sharing 2 cores with other "
             f"users' jobs, so epochs were capped uniformly for every model at {cfg.max_epochs} with "
             f"patience {cfg.patience}). Split 60/20/20 by demonstration, stratified by task, seeded by the run's "
             f"seed; all metrics on the held-out test split after post-processing (Viterbi over the grammar and "
             f"the hand's state with switch cost and per-therblig minimum "
             f"duration). Precision/recall/F1 with suffix _w are class-frequency WEIGHTED (Recall_w = frame accuracy, "
             f"the paper's 'recall'), _macro are unweighted means over the 7 therbligs. TP-range = [min, max] "
             f"per-task weighted recall (mean over seeds of the min and of the max). Values mean ± std over seeds. "
             f"'train s' and 'infer ms' (one 600-step sequence: network alone / plus decoding) are wall-clock on "
             f"the shared machine, about two runnable processes per core, so they overstate what a free core needs.",
             ""]
    header = ["Model", "seeds"] + [c[1] for c in METRIC_COLS] + ["TP-range", "train s", "infer ms (net / +post)", "params"]
    lines += ["## Held-out test split (6 training tasks)", "", "| " + " | ".join(header) + " |",
              "|" + "---|" * len(header)]
    table_rows = []
    for m in MAIN_MODELS:
        rs = [r for r in main if r["model"] == m]
        if not rs:
            continue
        row = [m, str(len(rs))]
        csvrow = {"model": m, "seeds": len(rs)}
        for key, _, nd in METRIC_COLS:
            vals = [r["test"][key] for r in rs]
            row.append(_ms(vals, nd))
            csvrow[f"{key}_mean"] = float(np.mean(vals))
            csvrow[f"{key}_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        row.append(f"[{np.mean([r['test']['tp_min'] for r in rs]):.2f}, {np.mean([r['test']['tp_max'] for r in rs]):.2f}]")
        row.append(_ms([r["train_time_s"] for r in rs], 0))
        row.append(f"{np.mean([r['infer_net_ms'] for r in rs]):.1f} / {np.mean([r['infer_full_ms'] for r in rs]):.1f}")
        row.append(f"{rs[0]['params'] / 1e3:.0f} k")
        csvrow.update(train_time_s=float(np.mean([r["train_time_s"] for r in rs])),
                      infer_net_ms=float(np.mean([r["infer_net_ms"] for r in rs])),
                      infer_full_ms=float(np.mean([r["infer_full_ms"] for r in rs])))
        if rs[0].get("novel"):
            for key in ("recall_w", "f1_m", "edit", "f1_50"):
                csvrow[f"novel_{key}_mean"] = float(np.mean([r["novel"][key] for r in rs]))
        table_rows.append(csvrow)
        lines.append("| " + " | ".join(row) + " |")
    # per therblig recall
    lines += ["", "## Per-therblig recall on the test split (%, mean over seeds)", "",
              "| Model | " + " | ".join(t.code for t in Therblig) + " |", "|---|" + "---|" * 7]
    for m in MAIN_MODELS:
        rs = [r for r in main if r["model"] == m]
        if rs:
            pc = np.nanmean(np.array([r["test_per_class"] for r in rs], dtype=float), 0)
            lines.append(f"| {m} | " + " | ".join(f"{v:.1f}" for v in pc) + " |")
    # novel tasks
    if any(r.get("novel") for r in main):
        tasks = sorted({t for r in main if r.get("novel_per_task") for t in r["novel_per_task"]})
        lines += ["", "## Novel tasks (never in training): weighted recall per task (%, mean ± std over seeds)", "",
                  "| Model | all (Recall_w) | F1_macro | Edit | F1@50 | " + " | ".join(tasks) + " |",
                  "|---|---|---|---|---|" + "---|" * len(tasks)]
        for m in MAIN_MODELS:
            rs = [r for r in main if r["model"] == m and r.get("novel")]
            if rs:
                cells = [_ms([r["novel"][k] for r in rs], 2) for k in ("recall_w", "f1_m", "edit", "f1_50")]
                cells += [_ms([r["novel_per_task"][t] for r in rs], 2) for t in tasks]
                lines.append(f"| {m} | " + " | ".join(cells) + " |")
    # size ablation
    if size_recs:
        lines += ["", f"## Dataset-size ablation ({primary}; total demonstrations, split 60/20/20 for train/val; "
                  "the test split is the full-data test split of the seed)", "",
                  "| metric | " + " | ".join(f"{n} demos" for n in SIZES) + " |", "|---|" + "---|" * len(SIZES)]
        for key, title in (("recall_w", "Recall_w"), ("precision_w", "Precision_w"), ("f1_w", "F1_w"),
                           ("edit", "Edit")):
            cells = []
            for n in SIZES:
                vals = [r["test"][key] for r in size_recs if r["size"] == n]
                cells.append(_ms(vals, 2) + (f" (n={len(vals)})" if vals else ""))
            lines.append(f"| {title} | " + " | ".join(cells) + " |")
    missing = [r for r in _run_list(args) if not _run_path(out, *r).exists()]
    lines += ["", f"Runs cached: {len(recs)}; planned but not run within the budget: {len(missing)}"
              + (" (" + ", ".join(f"{k}:{m}:{n}:s{s}" for k, m, n, s in missing[:40])
                 + (" ..." if len(missing) > 40 else "") + ")" if missing else "") + "."]
    md = out / "benchmark.md"
    atomic_write_bytes(md, ("\n".join(lines) + "\n").encode())
    _write_csvs(out, table_rows, recs)
    return md


def _write_csv(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        w.writeheader()
        w.writerows(rows)
    atomic_write_bytes(path, buf.getvalue().encode())


def _write_csvs(out: Path, table_rows: list[dict], recs: list[dict]) -> None:
    """``OUT/table.csv`` (one row per model) and ``OUT/runs.csv`` (one row per cached run)."""
    _write_csv(out / "table.csv", table_rows)
    flat = [{"kind": r["kind"], "model": r["model"], "size": r["size"], "seed": r["seed"], "epochs": r["epochs"],
             "train_time_s": r["train_time_s"], "infer_net_ms": r["infer_net_ms"],
             **{f"test_{k}": v for k, v in r["test"].items()},
             **{f"novel_{k}": v for k, v in (r.get("novel") or {}).items()}} for r in recs]
    _write_csv(out / "runs.csv", flat)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="folder of the 312 training-task demonstrations")
    p.add_argument("--novel", default=None, help="folder of novel-task demonstrations")
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=5, help="seeds for every model")
    p.add_argument("--mgsf-seeds", type=int, default=20, help="seeds of the primary model")
    p.add_argument("--primary", default="MGSF+TCN", help="the model given --mgsf-seeds seeds and the size ablation")
    p.add_argument("--models", default=None, help="comma-separated models (default: all of Table II)")
    p.add_argument("--ablation-seeds", type=int, default=3)
    p.add_argument("--epochs", type=int, default=10, help="max epochs (same for every model)")
    p.add_argument("--patience", type=int, default=3)
    p.add_argument("--budget-min", type=float, default=60.0, help="stop starting runs after this many minutes")
    p.add_argument("--shard", default="0/1", help="i/k: run every k-th run starting at i")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--report", action="store_true", help="only aggregate cached runs")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from tbbf_planner.segmentation.data import load_folder
    from tbbf_planner.segmentation.train import TrainConfig

    out = Path(args.out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    cfg = replace(TrainConfig(), max_epochs=args.epochs, patience=args.patience, threads=args.threads)
    if not args.report:
        i, k = (int(v) for v in args.shard.split("/"))
        items = load_folder(args.data)
        novel = load_folder(args.novel) if args.novel else []
        t0 = time.perf_counter()
        for j, run in enumerate(_run_list(args)):
            if j % k != i or _run_path(out, *run).exists():
                continue
            if time.perf_counter() - t0 > 60 * args.budget_min:
                logger.info("budget of %.0f min spent; not starting %s", args.budget_min, run)
                break
            logger.info("run %s", run)
            rec = run_one(*run, items, novel, cfg, out)
            logger.info("done %s: test recall_w %.2f edit %.1f (%.0f s)", run, rec["test"]["recall_w"],
                        rec["test"]["edit"], rec["train_time_s"])
    md = report(out, args, cfg)
    logger.info("wrote %s", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
