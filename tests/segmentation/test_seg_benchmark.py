"""The benchmark's report aggregates cached runs (resumable) into the Table II layout."""

import argparse
import json

from tbbf_planner.segmentation.benchmark import _run_list, _run_path, report
from tbbf_planner.segmentation.train import TrainConfig


def _fake(kind, model, size, seed, recall):
    row = {k: recall for k in ("bce", "precision_w", "recall_w", "f1_w", "precision_m", "recall_m", "f1_m", "kappa",
                               "tp_min", "tp_max", "edit", "f1_10", "f1_25", "f1_50")}
    return {"kind": kind, "model": model, "size": size, "seed": seed, "epochs": 3, "train_time_s": 1.0,
            "infer_net_ms": 5.0, "infer_full_ms": 8.0, "params": 1000, "test": row,
            "test_per_task": {"a": recall}, "test_per_class": [recall] * 7, "novel": row,
            "novel_per_task": {"n1": recall}}


def test_report_from_cached_runs(tmp_path):
    args = argparse.Namespace(seeds=2, mgsf_seeds=3, ablation_seeds=1, budget_min=1.0)
    runs = _run_list(args)
    assert runs[0] == ("main", "MGSF+TCN", 312, 0) and ("size", "MGSF", 30, 0) in runs
    assert sum(r[1] == "MGSF" and r[0] == "main" for r in runs) == 3
    for kind, model, size, seed, rec in (("main", "MGSF", 312, 0, 90.0), ("main", "MGSF", 312, 1, 92.0),
                                         ("main", "TCN", 312, 0, 80.0), ("size", "MGSF", 30, 0, 60.0)):
        p = _run_path(tmp_path, kind, model, size, seed)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(_fake(kind, model, size, seed, rec)))
    md = report(tmp_path, args, TrainConfig(max_epochs=3)).read_text()
    assert "| MGSF | 2 | " in md and "91.00 ± 1.41" in md
    assert "| TCN | 1 | " in md and "Novel tasks" in md and "Dataset-size ablation" in md
    assert "planned but not run" in md
    assert (tmp_path / "table.csv").read_text().startswith("model,seeds")
