"""``tbbf segment train|predict``: thin verbs over the segmentation library (torch loads inside them)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tbbf_planner.argtypes import non_negative_int, positive_int

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``segment`` verbs to the ``tbbf`` parser (imports nothing heavy)."""
    seg = subparsers.add_parser("segment", help="therblig segmentation (MGSF and baselines)")
    sub = seg.add_subparsers(dest="segment_cmd", required=True)

    tr = sub.add_parser("train", help="train a segmentation model on a folder of labelled demonstrations")
    tr.add_argument("--data", required=True, metavar="DIR", help="folder of labelled demonstration .npz files")
    tr.add_argument("--model", default="MGSF+TCN",
                    help="MGSF+TCN (the default segmenter's), MGSF, GrNT, Adaptive-DF, Transformer, BiLSTM, TCN, MS-TCN")
    tr.add_argument("--seed", type=non_negative_int, default=0, help="split and initialisation seed")
    tr.add_argument("--out", required=True, metavar="PATH", help="checkpoint to write (.pt)")
    tr.add_argument("--epochs", type=positive_int, default=None, help="maximum epochs (default: the library's budget)")
    tr.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads")
    tr.add_argument("--feature-set", default=None, metavar="NAME",
                    help="network inputs: 'invariant' (default: no absolute joint angles / TCP pose) or 'all'")
    tr.set_defaults(func=cmd_train)

    pr = sub.add_parser("predict", help="segment one demonstration")
    pr.add_argument("demo", metavar="DEMO", help="demonstration .npz or .csv")
    pr.add_argument("-o", "--output", required=True, metavar="SEGMENTS.json")
    pr.add_argument("--model", default=None, metavar="CHECKPOINT", help="checkpoint (default: the shipped MGSF+TCN)")
    pr.add_argument("--plot", default=None, metavar="PNG", help="plot predicted (and true, if labelled) therbligs")
    pr.set_defaults(func=cmd_predict)


def cmd_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from rich.console import Console

    from tbbf_planner.segmentation.data import SplitDataset, load_folder
    from tbbf_planner.segmentation.evaluate import evaluate_model
    from tbbf_planner.segmentation.models import MODELS
    from tbbf_planner.segmentation.train import TrainConfig, save_checkpoint, train_model
    from tbbf_planner.errors import ValidationError

    if args.model not in MODELS:
        raise ValidationError(f"unknown model {args.model!r}", field="--model", expected="one of " + ", ".join(MODELS))
    console = Console()
    items = load_folder(args.data)
    data = SplitDataset.from_items(items, args.seed)
    cfg = TrainConfig(threads=args.threads)
    if args.epochs is not None:
        cfg = replace(cfg, max_epochs=args.epochs)
    if args.feature_set is not None:
        from tbbf_planner.segmentation.data import feature_columns

        feature_columns(args.feature_set)  # a clear error for an unknown name
        cfg = replace(cfg, feature_set=args.feature_set)
    console.print(f"training {args.model} (seed {args.seed}) on {len(data.train)} demonstrations, "
                  f"validating on {len(data.val)}, testing on {len(data.test)}")
    from tbbf_planner.progress import bars_wanted, progress_bar

    with progress_bar(f"training {args.model}", unit="epochs", console=console, enabled=bars_wanted()) as progress:
        res = train_model(data, args.model, args.seed, cfg, progress=progress)
    scores = evaluate_model(res.model, data.test)
    out = save_checkpoint(res.model, args.out, {"test_metrics": scores.row(), "per_task_recall": scores.per_task_recall})
    console.print(f"{res.stopped} after {len(res.history)} epochs ({res.train_time_s:.0f} s); test weighted recall "
                  f"{scores.recall_w:.2f} %, macro F1 {scores.f1_m:.2f} %, edit {scores.edit:.1f}, "
                  f"F1@50 {scores.f1_50:.1f} -> {out}")
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from rich.console import Console

    from tbbf_planner.demo import Demonstration
    from tbbf_planner.io import atomic_write_bytes
    from tbbf_planner.errors import TbbfError
    from tbbf_planner.segmentation.inference import SegmentationStatus, segment

    demo = Demonstration.load(args.demo)
    result = segment(demo, args.model)
    if result.status is not SegmentationStatus.OK:
        raise TbbfError(result.message, file=args.demo)
    atomic_write_bytes(args.output, result.to_json().encode())
    console = Console()
    console.print(f"{len(result.segments)} segments ({result.model}) -> {args.output}")
    if demo.labels is not None:
        acc = 100 * float((result.labels == demo.labels).mean())
        console.print(f"frame accuracy against the file's labels: {acc:.2f} %")
    if args.plot:
        from tbbf_planner.segmentation.plotting import plot_segmentation

        console.print(f"wrote {plot_segmentation(demo, result, Path(args.plot))}")
    return 0
