"""Measure a checkpoint for its model card: test-split and novel-task metrics, per task and per therblig,
CPU inference time, and a confusion-matrix PNG.

    python -m tbbf_planner.segmentation.card --checkpoint models/segmentation/mgsf_default.pt \\
        --data /work/data/train --novel /work/data/novel --out models/segmentation/metrics.json \
        [--extra novel_nominal=/work/data/novel_nominal ...]

``--extra NAME=DIR`` measures further labelled sets the same way (e.g. the novel tasks generated with the
task library's nominal masses, ``GeneratorConfig(payload_mass_range=None)``) under key ``NAME``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)


def measure(checkpoint: Path, data_dir: Path, novel_dir: Path | None, seed: int = 0, threads: int = 1,
            extra: dict[str, Path] | None = None) -> dict:
    import torch

    from tbbf_planner.demo import Demonstration
    from tbbf_planner.segmentation.data import SplitDataset, load_folder
    from tbbf_planner.segmentation.evaluate import evaluate_model
    from tbbf_planner.segmentation.inference import segment
    from tbbf_planner.segmentation.train import load_checkpoint
    from tbbf_planner.therbligs import Therblig

    torch.set_num_threads(threads)
    model = load_checkpoint(checkpoint)
    data = SplitDataset.from_items(load_folder(data_dir), seed)
    assert [it.name for it in data.test] == model.info.get("test_files", [it.name for it in data.test])
    out: dict = {"checkpoint": str(checkpoint), "info": {k: v for k, v in model.info.items()
                                                         if k not in ("train_files", "test_files")}}
    codes = [t.code for t in Therblig]
    sets = [("test", lambda: data.test), ("novel", lambda: load_folder(novel_dir) if novel_dir else [])]
    sets += [(k, (lambda d=d: load_folder(d))) for k, d in (extra or {}).items()]
    for name, get_items in sets:
        items = get_items()
        if not items:
            continue
        for post in (True, False):
            s = evaluate_model(model, items, postprocess=post)
            key = name if post else f"{name}_raw_argmax"
            out[key] = {**s.row(), "per_task_recall": s.per_task_recall,
                        "per_class_recall": dict(zip(codes, s.per_class_recall)), "n_demos": len(items)}
            if post:
                out[f"{name}_confusion"] = s.confusion.tolist()
    # inference time of segment() on one 600-step demonstration (network + post-processing)
    demo = Demonstration.load(sorted(Path(data_dir).glob("*.npz"))[0])
    segment(demo, model)
    ts, cpu = [], []
    for _ in range(30):
        t0, c0 = time.perf_counter(), time.process_time()
        segment(demo, model)
        ts.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    # wall-clock depends on what else the machine runs; process CPU time is what one free core would need
    out["segment_ms_median"] = 1e3 * float(np.median(ts))
    out["segment_ms_p90"] = 1e3 * float(np.percentile(ts, 90))
    out["segment_cpu_ms_median"] = 1e3 * float(np.median(cpu))
    out["torch_threads"] = threads
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--novel", default=None)
    p.add_argument("--out", required=True, help="metrics JSON; a confusion PNG is written beside it")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--extra", action="append", default=[], metavar="NAME=DIR",
                   help="a further labelled set to measure, reported under NAME")
    args = p.parse_args(argv)
    extra = {}
    for e in args.extra:
        k, _, d = e.partition("=")
        if not k or not d:
            p.error(f"--extra {e!r}: expected NAME=DIR")
        extra[k] = Path(d)
    logging.basicConfig(level=logging.INFO)
    from tbbf_planner.io import atomic_write_bytes
    from tbbf_planner.segmentation.metrics import plot_confusion

    res = measure(Path(args.checkpoint), Path(args.data), Path(args.novel) if args.novel else None, args.seed,
                  args.threads, extra)
    out = Path(args.out)
    atomic_write_bytes(out, json.dumps(res, indent=1).encode())
    plot_confusion(np.array(res["test_confusion"]), out.with_name("confusion_test.png"),
                   "MGSF default: test split (row-normalised %)")
    if "novel_confusion" in res:
        plot_confusion(np.array(res["novel_confusion"]), out.with_name("confusion_novel.png"),
                       "MGSF default: novel tasks (row-normalised %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
