"""Mask backends by name: ``classical`` (:class:`~tbbf_planner.perception.segment.ClassicalBackend`, the
default) and ``yolo`` (:class:`~tbbf_planner.perception.yolo.YoloBackend`, the trained segmenter).
Only the standard library at module level; a backend's own imports happen when it is made or runs."""

from __future__ import annotations

from tbbf_planner.errors import ValidationError

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "make_backend"]

#: the backend names ``tbbf register --masks`` and the perception benchmark's ``--masks`` accept
BACKENDS = ("classical", "yolo")
DEFAULT_BACKEND = "classical"


def make_backend(name: str = DEFAULT_BACKEND, **kw):
    """A new mask backend called ``name`` (keywords go to its constructor)."""
    if name == "classical":
        from tbbf_planner.perception.segment import ClassicalBackend

        return ClassicalBackend(**kw)
    if name == "yolo":
        from tbbf_planner.perception.yolo import YoloBackend

        return YoloBackend(**kw)
    raise ValidationError(f"unknown mask backend {name!r}", field="masks", expected="one of " + ", ".join(BACKENDS))
