"""Train the one-class instance segmenter (ultralytics YOLOv8n-seg from its model yaml, no pretrained weights).

``python -m tbbf_planner.perception.detector_train --data DIR -o models/perception/ [--epochs E] [--imgsz 320]
[--batch 16] [--seed 0] [--threads 1]``

``DIR`` is a dataset written by :mod:`tbbf_planner.perception.detector_data` (its ``data.yaml``). Training runs
on the CPU, seeded (``seed``, ``deterministic=True``: ultralytics' ``init_seeds`` with torch's deterministic
algorithms where they exist), ``workers=0`` (images loaded in the training process, cached in memory),
``threads`` torch threads (set again when training starts, after ultralytics' device selection sets its
own), no validation until the last epoch. A short CPU budget buys few epochs, so every batch is an
optimiser step (``nbs`` = ``batch``: no gradient accumulation up to ultralytics' nominal 64) and the warm-up
lasts one epoch. The run folder is ``OUT/runs/`` (not shipped); the weights, stripped of the optimiser,
are copied to ``OUT/`` :data:`WEIGHTS_NAME`, and the held-out figures (box and mask mAP50 / mAP50-95 on
``val`` and, where the data yaml names one, on ``test``: the novel tasks' scenes) with the training time
and command to ``OUT/`` :data:`METRICS_NAME`.

:func:`ultralytics_env` is the offline set-up every ultralytics user of the package calls first:
``YOLO_OFFLINE=1``, a ``YOLO_CONFIG_DIR`` (``~/.cache/tbbf_planner/ultralytics`` unless set) holding a
font where ultralytics looks for one (matplotlib's DejaVuSans copied as ``Arial.ttf``), so it never tries
the network. Only the standard library at module level.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path

from tbbf_planner.errors import ValidationError

__all__ = ["WEIGHTS_NAME", "METRICS_NAME", "ultralytics_env", "train", "evaluate", "main"]

logger = logging.getLogger(__name__)

WEIGHTS_NAME = "yolov8n_seg_object.pt"
METRICS_NAME = "yolov8n_seg_object.metrics.json"
MODEL_YAML = "yolov8n-seg.yaml"


def ultralytics_env() -> Path:
    """Set ultralytics up to run offline (module docstring); returns the config folder. Call before importing
    ultralytics."""
    os.environ["YOLO_OFFLINE"] = "1"
    cfg = Path(os.environ.get("YOLO_CONFIG_DIR") or Path.home() / ".cache" / "tbbf_planner" / "ultralytics")
    os.environ["YOLO_CONFIG_DIR"] = str(cfg)
    font = cfg / "Ultralytics" / "Arial.ttf"
    if not font.exists():
        import matplotlib

        src = Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        font.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, font)
    return cfg


def _data_yaml(data: str | Path) -> Path:
    p = Path(data)
    p = p / "data.yaml" if p.is_dir() else p
    if not p.exists():
        raise ValidationError("no data.yaml", file=p, field="--data",
                              expected="a dataset folder written by python -m tbbf_planner.perception.detector_data")
    return p


def train(data: str | Path, out: str | Path, *, epochs: int = 20, imgsz: int = 320, batch: int = 16, seed: int = 0,
          threads: int = 1, close_mosaic: int = 3, time_min: float | None = None) -> dict:
    """Train (module docstring); returns what :data:`METRICS_NAME` holds. With ``time_min`` ultralytics
    trains for that wall time instead, as many epochs as fit (its ``time`` argument: the epoch count is
    re-estimated after each epoch and the learning-rate schedule follows it); the epochs run are recorded.

    Long: one linear script of ultralytics calls (set-up, train, copy, evaluate, write) that reads best whole."""
    ultralytics_env()
    import torch
    from ultralytics import YOLO

    from tbbf_planner.machine import describe_machine

    yaml = _data_yaml(data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(threads)
    model = YOLO(MODEL_YAML)
    model.add_callback("on_train_start", lambda trainer: torch.set_num_threads(threads))
    t0, c0 = time.perf_counter(), time.process_time()
    model.train(data=str(yaml), epochs=epochs, imgsz=imgsz, batch=batch, workers=0, device="cpu", seed=seed,
                deterministic=True, project=str((out / "runs").resolve()), name="train", exist_ok=True,
                plots=False, val=False, amp=False, close_mosaic=close_mosaic, verbose=False, cache="ram",
                nbs=batch, warmup_epochs=1.0,
                **({"time": time_min / 60.0} if time_min else {}))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    run = out / "runs" / "train" / "weights"
    src = run / "best.pt" if (run / "best.pt").exists() else run / "last.pt"
    shutil.copyfile(src, out / WEIGHTS_NAME)
    metrics = {
        "weights": WEIGHTS_NAME, "model_yaml": MODEL_YAML, "data": str(yaml), "imgsz": imgsz,
        "epochs": int(model.trainer.epoch) + 1 if getattr(model, "trainer", None) else epochs, "time_min": time_min,
        "batch": batch, "seed": seed, "threads": threads, "train_wall_s": round(wall, 1),
        "train_cpu_s": round(cpu, 1), "weights_bytes": (out / WEIGHTS_NAME).stat().st_size,
        "machine": f"{describe_machine()} torch {torch.__version__}, CPU only, {threads} thread(s)",
        "command": "python -m tbbf_planner.perception.detector_train " + " ".join(sys.argv[1:]),
    }
    metrics.update(evaluate(out / WEIGHTS_NAME, yaml, imgsz=imgsz))
    (out / METRICS_NAME).write_text(json.dumps(metrics, indent=1))
    return metrics


def evaluate(weights: str | Path, data: str | Path, *, imgsz: int = 320) -> dict:
    """Box and mask mAP50 / mAP50-95 of ``weights`` on the data yaml's ``val`` and (if named) ``test`` split."""
    ultralytics_env()
    from ultralytics import YOLO

    yaml = _data_yaml(data)
    model = YOLO(str(weights))
    out = {}
    splits = ["val"] + (["test"] if "\ntest:" in "\n" + yaml.read_text() else [])
    for split in splits:
        r = model.val(data=str(yaml), split=split, imgsz=imgsz, batch=16, workers=0, device="cpu", plots=False,
                      verbose=False, project=str(Path(weights).parent / "runs"), name=f"val_{split}", exist_ok=True)
        key = "novel" if split == "test" else "val"
        out[key] = {"box_map50": round(float(r.box.map50), 4), "box_map50_95": round(float(r.box.map), 4),
                    "mask_map50": round(float(r.seg.map50), 4), "mask_map50_95": round(float(r.seg.map), 4),
                    "box_precision": round(float(r.box.mp), 4), "box_recall": round(float(r.box.mr), 4)}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tbbf_planner.perception.detector_train",
                                description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, metavar="DIR", help="a detector_data dataset folder (or its data.yaml)")
    p.add_argument("-o", "--output", required=True, metavar="OUT/")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--close-mosaic", type=int, default=3, help="last epochs trained without mosaic")
    p.add_argument("--time-min", type=float, default=None,
                   help="train for this many minutes of wall time (as many epochs as fit) instead of --epochs")
    p.add_argument("--eval-only", action="store_true", help="only evaluate OUT/" + WEIGHTS_NAME)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    if a.eval_only:
        m = evaluate(Path(a.output) / WEIGHTS_NAME, a.data, imgsz=a.imgsz)
    else:
        m = train(a.data, a.output, epochs=a.epochs, imgsz=a.imgsz, batch=a.batch, seed=a.seed, threads=a.threads,
                  close_mosaic=a.close_mosaic, time_min=a.time_min)
    print(json.dumps(m, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
