"""Faults the perception benchmark injects, and the feature-snapping baselines of the alignment score.

Faults (each seeded by the caller's generator):

* ``calib``: the issue's hand-eye calibration error — both images rendered by a camera turned by up to
  1 degree (random axis) and moved by up to 5 mm per axis, while perception is given the calibrated one;
* ``calib_large``: the same with a shift of 1-3 cm (random direction) and a turn of 1-3 degrees;
* ``grasp``: every Grasp keyframe of the demonstration 1-3 cm off the grasped object's axis (across a
  box's major axis, any direction for a cylinder): the hand closed off-centre; the images are unchanged;
* ``none``: nothing.

Baselines of the alignment score (:func:`snap_point`): the prompt's pixel moved to the mean of its
``k`` nearest keypoints (brute-force k-nearest-neighbour search in the image, within ``radius_px``) of one
OpenCV detector — SIFT, ORB, AKAZE, BRISK, FAST or GFTT (Shi-Tomasi corners); AKAZE and BRISK only where
the installed OpenCV has them (OpenCV 5.1 has not) — on the demonstration image: texture sits on objects,
not on the plain table, so features pull a point that missed towards the object; a point with no keypoint
within reach stays. ``knn`` is the same search over the union of all the detectors' keypoints.
Only the benchmark uses this module; it reads the ground truth to inject the faults.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["FAULTS", "miscalibrated_camera", "offset_grasps", "DETECTORS", "keypoints", "snap_point"]

FAULTS = ("none", "calib", "calib_large", "grasp")
#: (shift m, turn deg) ranges of the calibration faults: (lo, hi) each
_CALIB = {"calib": ((0.0, 0.005), (0.0, 1.0)), "calib_large": ((0.01, 0.03), (1.0, 3.0))}
#: m: the range of the off-axis grasp fault
GRASP_OFFSET = (0.01, 0.03)


def miscalibrated_camera(camera, fault: str, rng: np.random.Generator):
    """``camera`` with its hand-eye pose ``X_BC`` off as the calibration ``fault`` says (module docstring)."""
    from scipy.spatial.transform import Rotation

    (p_lo, p_hi), (d_lo, d_hi) = _CALIB[fault]
    axis = rng.normal(size=3)
    turn = math.radians(rng.uniform(d_lo, d_hi)) * rng.choice([-1.0, 1.0])
    rot = Rotation.from_rotvec(axis / np.linalg.norm(axis) * turn)
    X = camera.X_BC.copy()
    X[:3, :3] = rot.as_matrix() @ X[:3, :3]
    if fault == "calib":
        X[:3, 3] += rng.uniform(-p_hi, p_hi, 3)
    else:
        d = rng.normal(size=3)
        X[:3, 3] += d / np.linalg.norm(d) * rng.uniform(p_lo, p_hi)
    return dataclasses.replace(camera, X_BC=X)


def offset_grasps(prompts, true_scene, rng: np.random.Generator) -> list:
    """``prompts`` with every Grasp keyframe moved 1-3 cm off its object's axis (``true_scene`` gives the
    axis; prompts of unknown objects are left)."""
    from tbbf_planner.therbligs import Therblig

    out = []
    for p in prompts:
        if p.therblig != Therblig.GRASP or p.obj not in true_scene.object_names:
            out.append(p)
            continue
        o = true_scene.object(p.obj)
        ang = o.yaw + math.pi / 2 if o.spec.shape == "box" else rng.uniform(-math.pi, math.pi)
        r = rng.uniform(*GRASP_OFFSET) * rng.choice([-1.0, 1.0])
        out.append(dataclasses.replace(p, p_WE=(p.p_WE[0] + r * math.cos(ang), p.p_WE[1] + r * math.sin(ang),
                                                p.p_WE[2])))
    return out


DETECTORS = ("sift", "orb", "akaze", "brisk", "fast", "gftt")
#: the OpenCV factory of each detector (AKAZE and BRISK left OpenCV 5's main modules: absent there)
_FACTORY = {"sift": ("SIFT_create", {}), "orb": ("ORB_create", {"nfeatures": 2000}), "akaze": ("AKAZE_create", {}),
            "brisk": ("BRISK_create", {}), "fast": ("FastFeatureDetector_create", {}),
            "gftt": ("GFTTDetector_create", {"maxCorners": 2000})}


def keypoints(rgb: np.ndarray) -> dict[str, np.ndarray | None]:
    """detector -> (N, 2) keypoint pixels of the image for each of :data:`DETECTORS` (None where this
    OpenCV lacks the detector), and ``knn``: all of them together."""
    import cv2

    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    out: dict[str, np.ndarray | None] = {}
    for k, (fn, kw) in _FACTORY.items():
        make = getattr(cv2, fn, None)
        out[k] = None if make is None else np.array(
            [kp.pt for kp in make(**kw).detect(gray, None)], dtype=np.float64).reshape(-1, 2)
    out["knn"] = np.concatenate([v for v in out.values() if v is not None])
    return out


def snap_point(uv: np.ndarray, pts: np.ndarray, k: int = 8, radius_px: float = 30.0) -> np.ndarray:
    """The pixel ``uv`` moved to the mean of its ``k`` nearest keypoints ``pts`` within ``radius_px``."""
    if len(pts) == 0 or not np.isfinite(uv).all():
        return np.asarray(uv, dtype=np.float64)
    d = np.hypot(pts[:, 0] - uv[0], pts[:, 1] - uv[1])
    near = np.argsort(d)[:k]
    near = near[d[near] <= radius_px]
    return pts[near].mean(axis=0) if len(near) else np.asarray(uv, dtype=np.float64)
