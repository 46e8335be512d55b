"""The segmenters of ``tbbf evaluate --segmenter``: which checkpoint predicts a trial's segments.

``mgsf`` is the shipped MGSF (:data:`tbbf_planner.segmentation.inference.DEFAULT_CHECKPOINT`), ``bert`` the
BERT-shaped Transformer encoder trained here (:data:`tbbf_planner.baselines.BERT_CHECKPOINT`, the segmenter
of the method ``bert``), anything else the path of a segmentation checkpoint. Light: nothing is loaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tbbf_planner.errors import ValidationError

__all__ = ["SEGMENTERS", "segmenter_checkpoint"]

#: the segmenters ``--segmenter`` names (or a checkpoint's path)
SEGMENTERS = ("mgsf", "bert")


def segmenter_checkpoint(segmenter: Any, method: str = "tbbf") -> Path | None:
    """The checkpoint ``segmenter`` names: None for ``mgsf`` (the shipped default), the BERT-like one for
    ``bert`` (and for every segmenter under the method ``bert``), else the path itself.

    Raises:
        ValidationError: not a name of :data:`SEGMENTERS` nor an existing checkpoint file (field ``--segmenter``).
    """
    if method == "bert" or segmenter == "bert":
        from tbbf_planner.baselines import BERT_CHECKPOINT

        if not BERT_CHECKPOINT.is_file():
            raise ValidationError("the BERT-like segmenter's checkpoint is missing", file=BERT_CHECKPOINT,
                                  field="--segmenter", expected="the checkpoint models/segmentation/README.md trains")
        return BERT_CHECKPOINT
    if segmenter == "mgsf":
        return None
    if not isinstance(segmenter, (str, Path)) or not str(segmenter) or not Path(segmenter).is_file():
        raise ValidationError(f"segmenter = {segmenter!r}", file=segmenter if isinstance(segmenter, (str, Path))
                              else None, field="--segmenter",
                              expected=" or ".join(SEGMENTERS) + " or the path of a segmentation checkpoint (.pt)")
    return Path(segmenter)
