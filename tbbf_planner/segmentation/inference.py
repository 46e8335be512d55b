"""Segment a demonstration with a trained network: ``segment(demo) -> Segmentation``.

When no model is given the shipped default checkpoint ``models/segmentation/mgsf_default.pt`` is used
(loaded once per process and cached). The frame probabilities ``(n, 7)`` come from the network; the
segments from :func:`tbbf_planner.segmentation.postprocess.clean_labels` (Viterbi decoding with a
switching cost, the therblig grammar seen in the model's training labels, a minimum duration per
therblig and the hand's state, empty at the first frame; every state but Use is charged on the frames
where the wrist force shows a press; a Transport Loaded between two Uses at one place, by the TCP's
positions, is part of the Use), so no one-frame flicker and no sequence the hand cannot perform (a Grasp
while holding, a Transport Loaded with an empty hand) reaches the planner.

The networks were trained at :data:`tbbf_planner.demo.RATE_HZ`: a demonstration sampled at another rate is
segmented at that rate (:meth:`~tbbf_planner.demo.Demonstration.resampled`) and the labels are brought
back to its own frames. Non-finite network inputs or scores (a broken checkpoint) are a failure, never
segments.
"""

from __future__ import annotations

import contextlib

import enum
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tbbf_planner.demo import FORCE_E, P_WE, RATE_HZ, Demonstration
from tbbf_planner.errors import ModelError, TbbfError, ValidationError
from tbbf_planner.therbligs import Segment, Therblig

__all__ = ["SegmentationStatus", "Segmentation", "segment", "default_checkpoint", "load_default_model"]

logger = logging.getLogger(__name__)

#: The shipped default checkpoint.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "segmentation" / "mgsf_default.pt"

_CACHE: dict[str, object] = {}


class SegmentationStatus(enum.StrEnum):
    OK = "ok"
    FAILED = "failed"


@dataclass
class Segmentation:
    """Result of :func:`segment`.

    Attributes:
        status: OK, or FAILED with ``message``.
        segments: contiguous half-open segments covering ``[0, n)``.
        probabilities: ``(n, 7)`` per-frame therblig probabilities (rows sum to 1), or None on failure.
        labels: ``(n,)`` the cleaned per-frame labels.
        model: the model's name (and checkpoint file).
        message: why it failed, when it did.
        error: the error it failed with, when it did.
    """

    status: SegmentationStatus
    segments: list[Segment] = field(default_factory=list)
    probabilities: np.ndarray | None = None
    labels: np.ndarray | None = None
    model: str = ""
    message: str = ""
    error: TbbfError | None = None

    def to_dict(self) -> dict:
        return {"status": self.status.value, "model": self.model, "message": self.message,
                "therbligs": [t.code for t in Therblig],
                "segments": [s.to_dict() for s in self.segments],
                "probabilities": None if self.probabilities is None else np.round(self.probabilities, 5).tolist()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


def default_checkpoint() -> Path:
    return DEFAULT_CHECKPOINT


def load_default_model():
    """The shipped default model (cached)."""
    from tbbf_planner.segmentation.train import load_checkpoint

    key = str(DEFAULT_CHECKPOINT)
    if key not in _CACHE:
        _CACHE[key] = load_checkpoint(DEFAULT_CHECKPOINT)
    return _CACHE[key]


#: torch CPU threads for inference. One: on this project's 2-core machine a 600-frame sequence takes about
#: 0.1 s with one thread and 0.6-1.7 s with torch's default two under load (the network is small; threads
#: only add synchronisation). ``segment(..., threads=None)`` keeps torch's own setting.
INFERENCE_THREADS = 1


@contextlib.contextmanager
def _torch_threads(n: int | None):
    if n is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def segment(demo: Demonstration, model=None, *, threads: int | None = INFERENCE_THREADS) -> Segmentation:
    """Segment ``demo`` into therbligs; a failure (unreadable or broken checkpoint, invalid demonstration,
    non-finite scores) is a FAILED result naming it, not an exception.

    Args:
        demo: a validated :class:`~tbbf_planner.demo.Demonstration` (labels, if any, are ignored).
        model: a :class:`~tbbf_planner.segmentation.train.SegmentationModel`, a checkpoint path, or None
            for the shipped default.
        threads: torch CPU threads while the network runs (restored after; None: torch's setting).
    """
    from tbbf_planner.segmentation.postprocess import clean_labels, labels_to_clean_segments

    try:
        if model is None:
            model = load_default_model()
        elif isinstance(model, (str, Path)):
            from tbbf_planner.segmentation.train import load_checkpoint

            model = load_checkpoint(model)
        from tbbf_planner._validate import check_type
        from tbbf_planner.demo import Demonstration

        check_type(demo, Demonstration, "demo", "a Demonstration")
        demo.validate()
        work = demo
        if abs(demo.rate_hz / RATE_HZ - 1.0) > 1e-3:
            work = demo.resampled(RATE_HZ)
            logger.warning("%s: segmenting at %g Hz (recorded at %.6g Hz)", demo.source or "demonstration",
                           RATE_HZ, demo.rate_hz)
        with _torch_threads(threads):
            prob = _probabilities(work, model)
        labels = clean_labels(prob, model.grammar, force=work.states[:, FORCE_E], p_WE=work.states[:, P_WE])
        if work is not demo:  # back to the demonstration's frames: the nearest segmented frame
            k = np.clip(np.rint((demo.t - work.t[0]) * RATE_HZ).astype(np.int64), 0, work.n_frames - 1)
            prob, labels = prob[k], labels[k]
        return Segmentation(SegmentationStatus.OK, labels_to_clean_segments(labels), prob, labels, model.name)
    except TbbfError as exc:
        logger.warning("segmentation failed: %s", exc)
        return Segmentation(SegmentationStatus.FAILED, model=getattr(model, "name", ""), message=str(exc), error=exc)


def _probabilities(demo: Demonstration, model) -> np.ndarray:
    """The network's frame probabilities ``(n, 7)`` for ``demo``, refusing non-finite inputs or scores."""
    from tbbf_planner.segmentation.data import FEATURE_NAMES, features

    x = features(demo.states, demo.rate_hz)
    bad = ~np.isfinite(x)
    if bad.any():
        frame, col = (int(v) for v in np.argwhere(bad)[0])
        raise ValidationError("a network input is not finite", file=demo.source,
                              field=f"features[{FEATURE_NAMES[col]}]", frame=frame,
                              expected="finite features of a valid demonstration")
    prob = model.predict_proba(x)
    bad_rows = ~np.isfinite(prob).all(axis=1)
    if bad_rows.any():
        raise ModelError(f"the network's therblig scores are not finite ({int(bad_rows.sum())} of {len(prob)} frames)",
                         file=getattr(model, "checkpoint", None) or getattr(model, "name", None),
                         field="probabilities", frame=int(np.flatnonzero(bad_rows)[0]),
                         expected="finite scores: a checkpoint with finite weights and a normaliser with std > 0")
    return prob
