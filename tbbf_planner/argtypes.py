"""Argument types of the ``tbbf`` verbs: a bad value is argparse's one-line usage error (exit 2), naming
the option and what was expected, never a traceback later on."""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "non_negative_int", "positive_float", "positive_int"]


def _int(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def positive_int(text: str) -> int:
    """A whole number ≥ 1."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 1")
    return v


def non_negative_int(text: str) -> int:
    """A whole number ≥ 0 (seeds)."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 0")
    return v


def finite_float(text: str) -> float:
    """A finite number (``1.0e6`` and ``1e6`` alike)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number > 0")
    return v
