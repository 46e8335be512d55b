"""Deterministic CPU training of a segmentation model, checkpoints, and frame-probability prediction.

The budget rule is the same for every model (:class:`TrainConfig`): Adam at ``lr``, mini-batches of
``batch_size`` whole demonstrations, at most ``max_epochs`` epochs, early stopping when the validation
BCE has not improved for ``patience`` epochs, and the weights of the best validation epoch are kept.
Loss: binary cross-entropy of the per-class sigmoid outputs against one-hot labels over valid frames
(the paper's loss); MS-TCN applies it to every stage and averages. Frame probabilities reported
downstream are the sigmoid outputs normalised to sum to one per frame.

Determinism: ``torch.manual_seed(seed)``, ``torch.use_deterministic_algorithms(True)``, a seeded
NumPy generator for the batch order, and ``torch.set_num_threads(threads)`` (default 1).
"""

from __future__ import annotations

import io
import logging
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.segmentation.data import FEATURE_NAMES, FEATURE_SETS, Item, Normalizer, SplitDataset, feature_columns
from tbbf_planner.therbligs import NUM_THERBLIGS

__all__ = ["TrainConfig", "TrainResult", "SegmentationModel", "train_model", "save_checkpoint",
           "load_checkpoint"]

logger = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    """The training budget and the network inputs, shared by every model (``feature_set``: a name of
    :data:`~tbbf_planner.segmentation.data.FEATURE_SETS`, default the layout-independent ``invariant``)."""

    max_epochs: int = 30
    patience: int = 5
    lr: float = 2e-3
    weight_decay: float = 1e-4
    batch_size: int = 8
    grad_clip: float = 1.0
    threads: int = 1
    max_seconds: float | None = None
    feature_set: str = "invariant"


@dataclass
class SegmentationModel:
    """A trained network with its input normalisation; ``predict_proba`` gives ``(n, 7)`` probabilities.
    ``checkpoint`` is the file it was loaded from (None when trained in this process)."""

    name: str
    net: object  # torch.nn.Module
    normalizer: Normalizer
    info: dict = field(default_factory=dict)
    feature_set: str = "all"
    checkpoint: str | None = None

    @property
    def grammar(self) -> np.ndarray | None:
        """``(7, 7)`` bool: therblig transitions seen in the training labels (for post-processing), or None."""
        g = self.info.get("grammar")
        return None if g is None else np.asarray(g, dtype=bool)

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """Frame probabilities ``(n, 7)`` for raw network features ``x (n, 40)`` (:func:`data.features`)."""
        return self.predict_proba_batch([x])[0]

    def predict_proba_batch(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        import torch

        self.net.eval()
        out = []
        with torch.inference_mode():
            for x in xs:
                cols = feature_columns(self.feature_set)
                t = torch.from_numpy(np.ascontiguousarray(self.normalizer(x)[:, cols]))[None]
                m = torch.ones(1, t.shape[1], dtype=torch.bool)
                p = torch.sigmoid(self.net(t, m))[0]
                p = p / p.sum(-1, keepdim=True).clamp_min(1e-9)
                out.append(p.numpy().astype(np.float64))
        return out


@dataclass
class TrainResult:
    model: SegmentationModel
    history: list[dict]
    best_epoch: int
    train_time_s: float
    stopped: str  # "early_stop" | "max_epochs" | "time_budget"


def _stack(items: list[Item], norm: Normalizer, cols: np.ndarray):
    import torch

    n = max(it.x.shape[0] for it in items)
    d = len(cols)
    X = np.zeros((len(items), n, d), np.float32)
    Y = np.zeros((len(items), n), np.int64)
    M = np.zeros((len(items), n), bool)
    for i, it in enumerate(items):
        k = it.x.shape[0]
        X[i, :k] = norm(it.x)[:, cols]
        Y[i, :k] = it.y
        M[i, :k] = True
    return torch.from_numpy(X), torch.from_numpy(Y), torch.from_numpy(M)


def _loss(net, x, y, m):
    import torch
    import torch.nn.functional as F

    outs = net.forward_all(x, m) if hasattr(net, "forward_all") else [net(x, m)]
    onehot = F.one_hot(y, 7).to(x.dtype)
    w = m[..., None].to(x.dtype)
    total = 0.0
    for z in outs:
        l = F.binary_cross_entropy_with_logits(z, onehot, reduction="none")
        total = total + (l * w).sum() / (w.sum() * 7)
    return total / len(outs), outs[-1]


def train_model(data: SplitDataset, model_name: str, seed: int, config: TrainConfig | None = None,
                progress=None) -> TrainResult:
    """Train ``model_name`` on ``data.train`` with early stopping on ``data.val`` (deterministic for ``seed``).
    ``progress(done, total)``, if given, is called after each epoch with the epochs done and ``max_epochs``."""
    import torch

    from tbbf_planner.segmentation.models import build_model

    cfg = config or TrainConfig()
    if not data.train or not data.val:
        raise ValidationError("training needs non-empty training and validation splits", field="data",
                              expected="at least 3 demonstrations per task")
    torch.set_num_threads(max(1, int(cfg.threads)))
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(seed)
    cols = feature_columns(cfg.feature_set)
    net = build_model(model_name, len(cols))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    Xtr, Ytr, Mtr = _stack(data.train, data.normalizer, cols)
    Xva, Yva, Mva = _stack(data.val, data.normalizer, cols)
    best, best_state, best_epoch, bad = float("inf"), None, -1, 0
    history = []
    stopped = "max_epochs"
    t0 = time.perf_counter()
    for epoch in range(cfg.max_epochs):
        net.train()
        order = rng.permutation(len(Xtr))
        tr_loss = 0.0
        for b in range(0, len(order), cfg.batch_size):
            idx = torch.from_numpy(order[b:b + cfg.batch_size])
            loss, _ = _loss(net, Xtr[idx], Ytr[idx], Mtr[idx])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            opt.step()
            tr_loss += float(loss.detach()) * len(idx)
        net.eval()
        with torch.no_grad():
            vl, vz = 0.0, []
            for b in range(0, len(Xva), 16):
                l, z = _loss(net, Xva[b:b + 16], Yva[b:b + 16], Mva[b:b + 16])
                vl += float(l) * len(Xva[b:b + 16])
                vz.append(z.argmax(-1))
            vl /= len(Xva)
            vacc = float(((torch.cat(vz) == Yva) & Mva).sum() / Mva.sum())
        history.append({"epoch": epoch, "train_loss": tr_loss / len(Xtr), "val_loss": vl, "val_acc": vacc})
        logger.info("%s seed %d epoch %d: train %.4f val %.4f acc %.4f", model_name, seed, epoch,
                    tr_loss / len(Xtr), vl, vacc)
        if progress is not None:
            progress(epoch + 1, cfg.max_epochs)
        if vl < best - 1e-5:
            best, best_epoch, bad = vl, epoch, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                stopped = "early_stop"
                break
        if cfg.max_seconds is not None and time.perf_counter() - t0 > cfg.max_seconds:
            stopped = "time_budget"
            break
    net.load_state_dict(best_state)
    net.eval()
    dt = time.perf_counter() - t0
    from tbbf_planner.segmentation.postprocess import grammar_from_labels

    grammar = grammar_from_labels([it.y for it in data.train]).astype(int).tolist()
    info = {"model": model_name, "seed": seed, "grammar": grammar, "config": asdict(cfg), "best_epoch": best_epoch,
            "best_val_loss": best, "n_train": len(data.train), "n_val": len(data.val), "n_test": len(data.test),
            "train_time_s": dt, "stopped": stopped, "train_files": [it.name for it in data.train],
            "test_files": [it.name for it in data.test]}
    model = SegmentationModel(model_name, net, data.normalizer, info, cfg.feature_set)
    return TrainResult(model, history, best_epoch, dt, stopped)


def save_checkpoint(model: SegmentationModel, path: str | Path, extra: dict | None = None) -> Path:
    """Write a checkpoint (weights, model name, normaliser, feature names, info) atomically."""
    import torch

    from tbbf_planner.io import atomic_write_bytes

    payload = {"version": CHECKPOINT_VERSION, "model": model.name, "state_dict": model.net.state_dict(),
               "normalizer": model.normalizer.to_dict(), "feature_names": list(FEATURE_NAMES),
               "feature_set": model.feature_set, "feature_set_names": list(FEATURE_SETS[model.feature_set]),
               "info": {**model.info, **(extra or {})}}
    buf = io.BytesIO()
    torch.save(payload, buf)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> SegmentationModel:
    """Load a checkpoint written by :func:`save_checkpoint`, validated: the model and feature names known,
    every tensor of the architecture present with its shape and finite, the normaliser finite, one entry
    per feature and ``std > 0``, the grammar ``(7, 7)`` of 0/1.

    Raises:
        ModelError: naming the file, the entry or tensor (``state_dict.head.weight``, ``normalizer.std[3]``)
            and what was expected.
    """
    import torch

    from tbbf_planner.segmentation.models import MODELS, build_model

    path = Path(path)
    if not path.exists():
        raise ModelError("no such checkpoint", file=path, expected="a .pt file from 'tbbf segment train'")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one user error
        raise ModelError(f"cannot read checkpoint ({exc})", file=path) from None
    if not isinstance(ck, Mapping):
        raise ModelError(f"the checkpoint holds a {type(ck).__name__}", file=path,
                         expected="a mapping written by save_checkpoint")
    for key in ("model", "state_dict", "normalizer", "feature_names"):
        if key not in ck:
            raise ModelError(f"checkpoint lacks '{key}'", file=path, field=key)
    if ck["model"] not in MODELS:
        raise ModelError(f"unknown model {ck['model']!r}", file=path, field="model",
                         expected="one of " + ", ".join(MODELS))
    if tuple(ck["feature_names"]) != FEATURE_NAMES:
        raise ModelError("checkpoint was trained on other features", file=path, field="feature_names",
                         expected=", ".join(FEATURE_NAMES))
    fs = ck.get("feature_set", "all")
    if fs not in FEATURE_SETS or list(FEATURE_SETS[fs]) != list(ck.get("feature_set_names", FEATURE_SETS[fs])):
        raise ModelError(f"checkpoint uses an unknown feature set {fs!r}", file=path, field="feature_set",
                         expected="one of " + ", ".join(FEATURE_SETS))
    net = build_model(ck["model"], len(FEATURE_SETS[fs]))
    _check_weights(ck["state_dict"], net.state_dict(), f"{ck['model']} on {len(FEATURE_SETS[fs])} features", path)
    normalizer = _checked_normalizer(ck["normalizer"], path)
    info = dict(ck.get("info") or {})
    _check_grammar(info.get("grammar"), path)
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return SegmentationModel(ck["model"], net, normalizer, info, fs, str(path))


def _check_weights(state: Any, expected: Mapping[str, Any], arch: str, path: Path) -> None:
    """Every tensor of the architecture (``expected``: its state dict) in ``state``, of its shape, finite."""
    import torch

    if not isinstance(state, Mapping):
        raise ModelError(f"state_dict is a {type(state).__name__}", file=path, field="state_dict",
                         expected="the network's tensors by name")
    for key, ref in expected.items():
        fld = f"state_dict.{key}"
        if key not in state:
            raise ModelError("tensor missing", file=path, field=fld,
                             expected=f"a tensor of shape {tuple(ref.shape)} ({arch})")
        v = state[key]
        if not torch.is_tensor(v) or tuple(v.shape) != tuple(ref.shape):
            raise ModelError(f"tensor has shape {tuple(getattr(v, 'shape', ()))}", file=path, field=fld,
                             expected=f"shape {tuple(ref.shape)} ({arch})")
        if v.is_floating_point() != ref.is_floating_point():
            raise ModelError(f"tensor has dtype {v.dtype}", file=path, field=fld, expected=f"dtype {ref.dtype}")
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            i = int(torch.nonzero(~torch.isfinite(v.reshape(-1)))[0])
            raise ModelError(f"non-finite weight {float(v.reshape(-1)[i])!r} at flat index {i}", file=path,
                             field=fld, expected="finite weights")
    extra = [k for k in state if k not in expected]
    if extra:
        raise ModelError(f"{len(extra)} tensor(s) the architecture does not have", file=path,
                         field=f"state_dict.{extra[0]}", expected=f"only the tensors of {arch}")


def _checked_normalizer(raw: Any, path: Path) -> Normalizer:
    """The normaliser: ``mean`` and ``std`` finite, one per :data:`FEATURE_NAMES` entry, ``std > 0``."""
    n = len(FEATURE_NAMES)
    if not isinstance(raw, Mapping):
        raise ModelError(f"normalizer is a {type(raw).__name__}", file=path, field="normalizer",
                         expected="{mean, std}")
    arrays = {}
    for key in ("mean", "std"):
        fld = f"normalizer.{key}"
        try:
            with np.errstate(over="ignore"):
                a = np.asarray(raw[key], dtype=np.float64).astype(np.float32)  # as it is applied
        except (KeyError, TypeError, ValueError):
            raise ModelError("missing or not numbers", file=path, field=fld, expected=f"{n} numbers") from None
        if a.shape != (n,):
            raise ModelError(f"has shape {a.shape}", file=path, field=fld,
                             expected=f"{n} numbers, one per feature ({FEATURE_NAMES[0]}..{FEATURE_NAMES[-1]})")
        bad = ~np.isfinite(a) | ((a <= 0.0) if key == "std" else False)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ModelError(f"{key} of feature {FEATURE_NAMES[i]} is {float(a[i])!r}", file=path,
                             field=f"{fld}[{i}]", expected="a finite float32" + (" > 0" if key == "std" else ""))
        arrays[key] = a
    return Normalizer(arrays["mean"], arrays["std"])


def _check_grammar(grammar: Any, path: Path) -> None:
    """``info.grammar``, when present: a ``(7, 7)`` matrix of 0/1."""
    if grammar is None:
        return
    try:
        g = np.asarray(grammar, dtype=np.float64)
    except (TypeError, ValueError):
        g = np.zeros(0)
    if g.shape != (NUM_THERBLIGS, NUM_THERBLIGS) or not np.isin(g, (0.0, 1.0)).all():
        raise ModelError(f"grammar has shape {g.shape}", file=path, field="info.grammar",
                         expected=f"a ({NUM_THERBLIGS}, {NUM_THERBLIGS}) matrix of 0/1 (allowed transitions)")
