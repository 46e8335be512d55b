"""Segmentation metrics: frame-level (BCE, precision/recall/F1, Cohen's kappa, TP-range, per-therblig
recall) and segment-level (edit score, F1@{10,25,50}) as in the action-segmentation literature.

Conventions:

* Frame-level precision, recall and F1 come in two averagings over the 7 classes: ``weighted``
  (each class weighted by its number of true frames, so weighted recall equals frame accuracy — the
  paper's "recall") and ``macro`` (plain mean over the classes present in the ground truth or the
  prediction). Values are percentages.
* TP-range is the ``[min, max]`` over tasks of the per-task weighted recall (frame accuracy within
  the task's demonstrations), as Table II reads.
* Edit score (Lea et al. 2016): ``100 · (1 − Levenshtein(P, G) / max(|P|, |G|))`` on the sequences of
  segment labels of one demonstration, averaged over demonstrations.
* F1@τ (Lea et al. 2017, as MS-TCN): predicted segments are matched in order to the unused ground-truth
  segment of the same class with the highest IoU; a match with IoU ≥ τ is a true positive, any other
  predicted segment a false positive, unmatched ground-truth segments false negatives; TP/FP/FN are
  summed over all demonstrations before ``F1 = 2PR/(P+R)``.
* Boundary error (the end-to-end harness's keyframe measure): for each true boundary between two
  segments, the frames to the nearest predicted boundary between the same two therbligs, or the
  demonstration's length where the prediction has none; the mean over all true boundaries.
* Hand-state violations: the predicted segments the hand's state forbids
  (:func:`tbbf_planner.segmentation.hand.hand_violations`, the hand empty at the first frame), summed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tbbf_planner.segmentation.hand import hand_violations
from tbbf_planner.therbligs import NUM_THERBLIGS, Therblig

__all__ = ["bce_loss", "confusion_matrix", "precision_recall_f1", "cohen_kappa", "edit_score", "f1_at_k",
           "segment_runs", "tp_range", "per_class_recall", "boundary_errors", "evaluate", "plot_confusion"]

K = NUM_THERBLIGS


def bce_loss(prob: np.ndarray, y: np.ndarray, eps: float = 1e-7) -> float:
    """Mean binary cross-entropy between per-class probabilities ``(n, 7)`` and one-hot ``y (n,)``."""
    p = np.clip(np.asarray(prob, dtype=np.float64), eps, 1 - eps)
    onehot = np.eye(K)[np.asarray(y)]
    return float(-(onehot * np.log(p) + (1 - onehot) * np.log(1 - p)).mean())


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, k: int = K) -> np.ndarray:
    """``C[i, j]`` = number of frames of true class i predicted as j, ``(k, k)`` int64."""
    return np.bincount(np.asarray(y_true) * k + np.asarray(y_pred), minlength=k * k).reshape(k, k).astype(np.int64)


def precision_recall_f1(cm: np.ndarray, average: str = "weighted") -> tuple[float, float, float]:
    """Precision, recall and F1 in % from a confusion matrix, ``average`` ``"weighted"`` or ``"macro"``."""
    tp = np.diag(cm).astype(float)
    support = cm.sum(1).astype(float)
    predicted = cm.sum(0).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        prec = np.where(predicted > 0, tp / predicted, 0.0)
        rec = np.where(support > 0, tp / support, 0.0)
        f1 = np.where(prec + rec > 0, 2 * prec * rec / (prec + rec), 0.0)
    if average == "weighted":
        w = support / max(support.sum(), 1.0)
        return tuple(float(100 * (v * w).sum()) for v in (prec, rec, f1))
    if average == "macro":
        present = (support > 0) | (predicted > 0)
        return tuple(float(100 * v[present].mean()) if present.any() else 0.0 for v in (prec, rec, f1))
    raise ValueError(f"average must be 'weighted' or 'macro', got {average!r}")


def per_class_recall(cm: np.ndarray) -> np.ndarray:
    """Recall in % per class ``(k,)``; NaN for classes without true frames."""
    support = cm.sum(1).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(support > 0, 100 * np.diag(cm) / support, np.nan)


def cohen_kappa(cm: np.ndarray) -> float:
    """Cohen's kappa in % from a confusion matrix."""
    n = cm.sum()
    if n == 0:
        return 0.0
    po = np.trace(cm) / n
    pe = float((cm.sum(0) * cm.sum(1)).sum()) / n ** 2
    return float(100 * (po - pe) / (1 - pe)) if pe < 1 else 100.0


def segment_runs(labels: Sequence[int] | np.ndarray) -> list[tuple[int, int, int]]:
    """Run-length encoding ``[(label, start, stop), ...]`` of per-frame labels."""
    lab = np.asarray(labels)
    if lab.size == 0:
        return []
    change = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [lab.size]])
    return [(int(lab[s]), int(s), int(e)) for s, e in zip(starts, stops)]


def _levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i] + [0] * len(b)
        for j, cb in enumerate(b, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb))
        prev = cur
    return prev[-1]


def edit_score(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Segmental edit score in % of one sequence (see the module docstring)."""
    g = [r[0] for r in segment_runs(y_true)]
    p = [r[0] for r in segment_runs(y_pred)]
    m = max(len(g), len(p))
    return 100.0 if m == 0 else float(100 * (1 - _levenshtein(p, g) / m))


def _tp_fp_fn(y_true: np.ndarray, y_pred: np.ndarray, tau: float) -> tuple[int, int, int]:
    gt = segment_runs(y_true)
    pr = segment_runs(y_pred)
    used = [False] * len(gt)
    tp = fp = 0
    for lab, s, e in pr:
        best, best_j = -1.0, -1
        for j, (gl, gs, ge) in enumerate(gt):
            if gl != lab or used[j]:
                continue
            inter = max(0, min(e, ge) - max(s, gs))
            union = max(e, ge) - min(s, gs)
            iou = inter / union
            if iou > best:
                best, best_j = iou, j
        if best_j >= 0 and best >= tau:
            tp += 1
            used[best_j] = True
        else:
            fp += 1
    return tp, fp, len(gt) - sum(used)


def f1_at_k(y_trues: Sequence[np.ndarray], y_preds: Sequence[np.ndarray], tau: float) -> float:
    """Segmental F1@τ in % over a set of sequences (TP/FP/FN summed, see the module docstring)."""
    tp = fp = fn = 0
    for yt, yp in zip(y_trues, y_preds):
        a, b, c = _tp_fp_fn(yt, yp, tau)
        tp, fp, fn = tp + a, fp + b, fn + c
    prec = tp / max(tp + fp, 1)
    rec = tp / max(tp + fn, 1)
    return float(100 * 2 * prec * rec / (prec + rec)) if prec + rec > 0 else 0.0


def boundary_errors(y_true: np.ndarray, y_pred: np.ndarray) -> list[float]:
    """Frames from each true boundary of one sequence to the nearest predicted boundary between the same two
    therbligs (the sequence's length where there is none), in the order of the true boundaries."""
    def bounds(lab):
        runs = segment_runs(lab)
        return [(a[0], b[0], b[1]) for a, b in zip(runs, runs[1:])]

    pred = bounds(y_pred)
    n = float(np.asarray(y_true).size)
    return [min((abs(f - g) for pa, pb, g in pred if (pa, pb) == (ta, tb)), default=n)
            for ta, tb, f in bounds(y_true)]


def tp_range(per_task_recall: dict[str, float]) -> tuple[float, float]:
    """``(min, max)`` of the per-task weighted recalls (%)."""
    v = list(per_task_recall.values())
    return (float(min(v)), float(max(v))) if v else (float("nan"), float("nan"))


@dataclass
class Scores:
    """Every metric of one evaluation (percentages except ``bce``)."""

    bce: float
    precision_w: float
    recall_w: float
    f1_w: float
    precision_m: float
    recall_m: float
    f1_m: float
    kappa: float
    tp_min: float
    tp_max: float
    edit: float
    f1_10: float
    f1_25: float
    f1_50: float
    per_task_recall: dict[str, float]
    per_class_recall: list[float]
    confusion: np.ndarray
    boundary_err: float = float("nan")
    hand_violations: int = 0

    def row(self) -> dict[str, float]:
        """The scalar metrics as a flat dict (for CSV / tables)."""
        return {k: float(v) for k, v in self.__dict__.items() if isinstance(v, (int, float))}


def evaluate(y_trues: Sequence[np.ndarray], probs: Sequence[np.ndarray], y_preds: Sequence[np.ndarray],
             tasks: Sequence[str]) -> Scores:
    """All metrics over a set of demonstrations: labels ``(n_i,)``, frame probabilities ``(n_i, 7)`` (for
    BCE), final predicted labels ``(n_i,)`` (after post-processing) and each demonstration's task."""
    yt_all = np.concatenate(y_trues)
    yp_all = np.concatenate(y_preds)
    cm = confusion_matrix(yt_all, yp_all)
    pw = precision_recall_f1(cm, "weighted")
    pm = precision_recall_f1(cm, "macro")
    per_task: dict[str, list] = {}
    for yt, yp, t in zip(y_trues, y_preds, tasks):
        c = per_task.setdefault(t, [0, 0])
        c[0] += int((yt == yp).sum())
        c[1] += yt.size
    ptr = {t: 100 * a / max(b, 1) for t, (a, b) in sorted(per_task.items())}
    lo, hi = tp_range(ptr)
    berr = [e for a, b in zip(y_trues, y_preds) for e in boundary_errors(a, b)]
    return Scores(
        bce=bce_loss(np.concatenate(probs), yt_all),
        precision_w=pw[0], recall_w=pw[1], f1_w=pw[2], precision_m=pm[0], recall_m=pm[1], f1_m=pm[2],
        kappa=cohen_kappa(cm), tp_min=lo, tp_max=hi,
        edit=float(np.mean([edit_score(a, b) for a, b in zip(y_trues, y_preds)])),
        f1_10=f1_at_k(y_trues, y_preds, 0.10), f1_25=f1_at_k(y_trues, y_preds, 0.25),
        f1_50=f1_at_k(y_trues, y_preds, 0.50),
        per_task_recall=ptr, per_class_recall=per_class_recall(cm).tolist(), confusion=cm,
        boundary_err=float(np.mean(berr)) if berr else float("nan"),
        hand_violations=sum(len(hand_violations(b)) for b in y_preds))


def plot_confusion(cm: np.ndarray, path: str | Path, title: str = "therblig confusion (row-normalised)") -> Path:
    """Write a confusion-matrix PNG (rows: true therblig, columns: predicted; row-normalised %)."""
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from tbbf_planner.io import atomic_write_bytes

    codes = [t.code for t in Therblig]
    with np.errstate(divide="ignore", invalid="ignore"):
        norm = np.nan_to_num(100 * cm / cm.sum(1, keepdims=True))
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=100)
    ax.set_xticks(range(K), codes)
    ax.set_yticks(range(K), codes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    for i in range(K):
        for j in range(K):
            if cm[i, j]:
                ax.text(j, i, f"{norm[i, j]:.0f}", ha="center", va="center", fontsize=7,
                        color="white" if norm[i, j] > 60 else "black")
    fig.colorbar(im, ax=ax, label="% of true frames")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
