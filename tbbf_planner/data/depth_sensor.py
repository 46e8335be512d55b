"""What a table-top RGB-D camera makes of a rendered depth image.

:func:`simulate_depth_sensor` turns an exact depth image (z in the camera frame C, m, as
:func:`tbbf_planner.data.render.render` returns it) into what a structured-light or active-stereo sensor
reports: Gaussian noise whose standard deviation grows with the square of the distance
(``sigma_1m * z**2``, the stereo depth-error law), holes on the background side of depth jumps (the
part of the background the projector or the second imager does not see next to an object's edge),
sparse random dropouts, nothing beyond the sensor's range, and quantisation to whole millimetres (a
16-bit depth image in mm). A missing reading is NaN. :func:`depth_to_mm` / :func:`depth_from_mm` are
the 16-bit form (0 = no reading). Only numpy at module level (cv2 inside).
"""

from __future__ import annotations

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["simulate_depth_sensor", "depth_to_mm", "depth_from_mm"]

#: m: depth noise standard deviation at 1 m (grows as z**2).
SIGMA_1M = 0.0012
#: m: a depth jump larger than this between neighbouring pixels leaves holes on its far side.
EDGE_JUMP = 0.012
#: fraction of the pixels on the far side of a depth jump that read nothing.
EDGE_HOLE_P = 0.7
#: fraction of all pixels that read nothing at random.
DROPOUT = 0.002
#: m: the sensor's range.
MAX_RANGE = 4.0
_MM = 1000.0


def simulate_depth_sensor(depth: np.ndarray, rng: np.random.Generator, *, sigma_1m: float = SIGMA_1M,
                          edge_jump: float = EDGE_JUMP, edge_hole_p: float = EDGE_HOLE_P,
                          dropout: float = DROPOUT, max_range: float = MAX_RANGE) -> np.ndarray:
    """A sensor's reading of the exact depth image ``depth`` (float (H, W), m; inf where nothing is hit).

    Returns:
        float32 (H, W), m, quantised to 1 mm; NaN where the sensor reads nothing (see the module docstring).
    """
    import cv2

    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValidationError(f"depth has shape {z.shape}", field="depth", expected="(H, W) m")
    valid = np.isfinite(z) & (z > 0.0) & (z <= max_range)
    zf = np.where(valid, z, 0.0)
    noisy = zf + rng.standard_normal(z.shape) * sigma_1m * zf * zf
    # far side of a depth jump: a pixel whose 3x3 neighbourhood holds a surface nearer by > edge_jump
    near = cv2.erode(np.where(valid, zf, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
    shadow = valid & (zf - near > edge_jump)
    holes = (shadow & (rng.random(z.shape) < edge_hole_p)) | (rng.random(z.shape) < dropout) | ~valid
    out = depth_from_mm(depth_to_mm(np.where(holes, np.nan, noisy)))
    return out


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float depth (m, NaN = none) -> uint16 mm (0 = none), rounded to the nearest millimetre."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0.0) & (d < 65.5)
    return np.where(ok, np.round(np.where(ok, d, 0.0) * _MM), 0).astype(np.uint16)


def depth_from_mm(mm: np.ndarray) -> np.ndarray:
    """uint16 mm (0 = none) -> float32 m (NaN = none)."""
    m = np.asarray(mm)
    return np.where(m > 0, m.astype(np.float64) / _MM, np.nan).astype(np.float32)
