"""Field validators shared by the scene model, the camera and the layout sampler.

Each checks one value of a dataclass or a JSON mapping and raises :class:`ValidationError` naming the
field and what was expected; ``where`` is a prefix such as ``"object 'cup': "`` put in front of the
message. Only numpy is imported.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["finite_float", "float_tuple", "check_str", "check_pose", "pose_to_list", "require", "json_seq",
           "prefixed"]


def finite_float(value: Any, field_name: str, where: str) -> float:
    """``value`` as a finite float (a bool is rejected)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}{field_name} is {value!r}, not a number", field=field_name,
                              expected="a finite float") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected="a finite float")
    return v


def float_tuple(value: Any, n: int | None, field_name: str, where: str, *, positive: bool = False,
                lo: float | None = None, hi: float | None = None, what: str = "") -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (any length when ``n`` is None), optionally all > 0 or
    all in [lo, hi]; ``what`` describes the expected value in the error."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValidationError(f"{where}{field_name} is {value!r}, not a sequence", field=field_name,
                              expected=what or f"{n} numbers")
    vals = tuple(finite_float(v, field_name, where) for v in value)
    if n is not None and len(vals) != n:
        raise ValidationError(f"{where}{field_name} has {len(vals)} values", field=field_name,
                              expected=what or f"{n} numbers")
    for v in vals:
        if positive and not v > 0.0:
            raise ValidationError(f"{where}{field_name} = {vals} has a value <= 0", field=field_name,
                                  expected=what or "positive values")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValidationError(f"{where}{field_name} = {vals} is out of range", field=field_name,
                                  expected=what or f"values in [{lo}, {hi}]")
    return vals


def check_str(value: Any, field_name: str, where: str, choices: Sequence[str] | None = None) -> str:
    """``value`` if it is a non-empty string (one of ``choices`` when given)."""
    if not isinstance(value, str) or not value.strip():
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected="a non-empty string")
    if choices is not None and value not in choices:
        shown = ", ".join(choices) if len(choices) <= 12 else ", ".join(choices[:12]) + ", ..."
        raise ValidationError(f"{where}{field_name} is {value!r}", field=field_name, expected=f"one of {shown}")
    return value


def check_pose(value: Any, field_name: str, where: str = "") -> np.ndarray:
    """Validate a 4x4 rigid transform; return a read-only float64 copy."""
    try:
        X = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}{field_name} is not numeric", field=field_name,
                              expected="a 4x4 homogeneous transform") from None
    if X.shape != (4, 4):
        raise ValidationError(f"{where}{field_name} has shape {X.shape}", field=field_name,
                              expected="a 4x4 homogeneous transform")
    if not np.all(np.isfinite(X)):
        raise ValidationError(f"{where}{field_name} has non-finite entries", field=field_name,
                              expected="a 4x4 homogeneous transform")
    if not np.allclose(X[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise ValidationError(f"{where}{field_name} last row is {X[3].tolist()}", field=field_name,
                              expected="last row [0, 0, 0, 1]")
    R = X[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ValidationError(f"{where}{field_name} rotation block is not a proper rotation", field=field_name,
                              expected="an orthonormal 3x3 block with determinant +1")
    X.setflags(write=False)
    return X


def pose_to_list(X: np.ndarray) -> list[list[float]]:
    """A 4x4 pose as nested lists of Python floats (for JSON)."""
    return [[float(v) for v in row] for row in np.asarray(X)]


def require(d: Any, key: str, where: str) -> Any:
    """``d[key]``; a clear error when ``d`` is not a mapping or lacks ``key``."""
    if not isinstance(d, Mapping):
        raise ValidationError(f"{where or 'value'} is {type(d).__name__}, not a mapping", field=where or key,
                              expected="a JSON object")
    if key not in d:
        path = f"{where}.{key}" if where else key
        raise ValidationError(f"missing key '{key}'", field=path, expected=f"a '{key}' entry")
    return d[key]


def json_seq(v: Any) -> Any:
    """A list from JSON becomes a tuple; anything else is passed on for the validator to reject."""
    return tuple(v) if isinstance(v, (list, tuple)) else v


def prefixed(e: ValidationError, prefix: str, file: str | Path | None = None) -> ValidationError:
    """The same error with ``prefix`` put in front of its field (``objects[2]`` + ``size``)."""
    fld = f"{prefix}.{e.field}" if e.field else prefix
    return ValidationError(e.message, file=file if file is not None else e.file, field=fld, expected=e.expected)


def check_type(value: Any, types: type | tuple[type, ...], field_name: str, expected: str) -> Any:
    """``value`` if it is an instance of ``types``; else a :class:`ValidationError` naming ``field_name``
    (a library call given the wrong kind of argument)."""
    if not isinstance(value, types):
        raise ValidationError(f"{field_name} is {type(value).__name__}", field=field_name, expected=expected)
    return value
