"""Checks on the images given to perception: named errors for images it cannot use.

The depth sensor model of generated images is :mod:`tbbf_planner.data.depth_sensor`.
"""

from __future__ import annotations

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["check_rgb", "check_depth"]


def check_rgb(rgb: object, width_px: int, height_px: int, *, file: str | None = None,
              field: str = "rgb") -> np.ndarray:
    """``rgb`` as a (H, W, 3) uint8 array of the camera's size with some content; else a named error."""
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValidationError(f"image has shape {getattr(rgb, 'shape', None)} dtype {getattr(rgb, 'dtype', None)}",
                              file=file, field=field, expected="an (H, W, 3) uint8 RGB image")
    if rgb.shape[:2] != (height_px, width_px):
        raise ValidationError(f"image is {rgb.shape[1]}x{rgb.shape[0]} px", file=file, field=field,
                              expected=f"{width_px}x{height_px} px, the calibrated camera's size")
    if float(rgb.std()) < 1.0:
        raise ValidationError(f"image is blank (one colour, std {float(rgb.std()):.2f})", file=file, field=field,
                              expected="a camera image of the table and objects")
    return rgb


def check_depth(depth: object, width_px: int, height_px: int, *, file: str | None = None,
                field: str = "depth") -> np.ndarray:
    """``depth`` as float32 (H, W) m (NaN = no reading) of the camera's size; else a named error."""
    if depth is None:
        raise ValidationError("no depth image", file=file, field=field,
                              expected="an (H, W) depth image in m (the classical backend needs depth)")
    if not isinstance(depth, np.ndarray) or depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValidationError(f"depth has shape {getattr(depth, 'shape', None)} dtype {getattr(depth, 'dtype', None)}",
                              file=file, field=field, expected="an (H, W) float depth image in m")
    if depth.shape != (height_px, width_px):
        raise ValidationError(f"depth is {depth.shape[1]}x{depth.shape[0]} px", file=file, field=field,
                              expected=f"{width_px}x{height_px} px, the calibrated camera's size")
    d = depth.astype(np.float32, copy=False)
    finite = np.isfinite(d)
    if finite.mean() < 0.2:
        raise ValidationError(f"only {finite.mean():.0%} of the depth pixels have a reading", file=file, field=field,
                              expected="a depth image with readings on most of the table")
    if (d[finite] <= 0.0).any():
        raise ValidationError("depth has values <= 0", file=file, field=field, expected="depth > 0 m or NaN")
    return d
