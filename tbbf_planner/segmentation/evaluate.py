"""Evaluate a trained model on a list of demonstrations (network -> post-processing -> metrics)."""

from __future__ import annotations

from tbbf_planner.segmentation.data import Item
from tbbf_planner.segmentation.metrics import Scores, evaluate
from tbbf_planner.segmentation.postprocess import clean_labels

__all__ = ["evaluate_model"]


def evaluate_model(model, items: list[Item], *, postprocess: bool = True, **decoder) -> Scores:
    """All metrics of ``model`` on ``items`` (labels after post-processing unless ``postprocess=False``;
    ``decoder``: keyword arguments of :func:`~tbbf_planner.segmentation.postprocess.clean_labels`, e.g.
    ``hand=False`` for the grammar-only decoder)."""
    probs = model.predict_proba_batch([it.x for it in items])
    preds = [clean_labels(p, model.grammar, **decoder) if postprocess else p.argmax(1) for p in probs]
    return evaluate([it.y for it in items], probs, preds, [it.task for it in items])
