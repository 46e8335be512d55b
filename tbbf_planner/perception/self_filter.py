"""The robot self-filter: the arm's own pixels are neither an object nor an obstacle.

A real system knows its arm's joint angles when an image is taken (the encoders, stamped with the frame)
and where its camera is (the hand-eye calibration), so it can draw its own body into the image and leave
it out of what it perceives. This module does exactly that, from what a real system has and nothing
else: the joint angles the image records (a demonstration's ``meta["image_robot_q"]``, the angles of its
first state; a new-scene image's ``meta["robot_q"]``), the CALIBRATED camera (not the pose the image was
really taken from, which a calibration error moves) and the project's robot model, rendered alone
(:func:`tbbf_planner.data.render_robot.robot_label_image`). The renderer's own robot labels are never
read. The mask is grown by :data:`PAD_PX` pixels for the calibration error (±5 mm, ±1° move the arm's
outline by a few pixels), blur and depth holes at its edges.

In a :class:`FilteredView` the mask travels with the view; the classical backend
(:class:`~tbbf_planner.perception.segment.ClassicalBackend`) keeps the arm's pixels out of the
foreground, and gives the grown margin the arm's height so an object's face next to the arm counts the
arm as an occluder (:mod:`~tbbf_planner.perception.occlusion`): an object the arm partly hides is seen as
partly hidden, not as smaller. An image that records no joint angles (a ray-caster image, which draws no
arm, or a user's file without them) is not filtered.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.planar import View

logger = logging.getLogger(__name__)

__all__ = ["PAD_PX", "FilteredView", "arm_mask", "self_filtered", "demo_robot_q", "image_robot_q", "robot_mask_of",
           "arm_as_occluder"]

#: px: the arm's rendered mask is grown by this much (calibration error, blur, depth holes at its edge)
PAD_PX = 5


@dataclass(frozen=True, eq=False)
class FilteredView(View):
    """A :class:`~tbbf_planner.perception.planar.View` with the arm's pixels (``robot_mask``, bool (H, W),
    grown by the pad) that the perception leaves out; ``robot_core`` the mask before growing."""

    robot_mask: np.ndarray | None = None
    robot_core: np.ndarray | None = None


def _q_from(meta: dict, key: str, file) -> np.ndarray | None:
    raw = (meta or {}).get(key)
    if raw is None:
        return None
    q = np.asarray(raw, dtype=float) if isinstance(raw, (list, tuple, np.ndarray)) else np.full(0, np.nan)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValidationError(f"{key} is {raw!r}", file=file, field=f"meta.{key}",
                              expected="the arm's 7 joint angles (rad) when the image was taken")
    return q


def demo_robot_q(demo) -> np.ndarray | None:
    """The arm's joint angles in ``demo``'s image (``meta["image_robot_q"]``), or None when none are recorded."""
    return _q_from(getattr(demo, "meta", {}), "image_robot_q", getattr(demo, "source", None))


def image_robot_q(image) -> np.ndarray | None:
    """The arm's joint angles in a :class:`~tbbf_planner.perception.scene_image.SceneImage` (``meta["robot_q"]``)."""
    return _q_from(getattr(image, "meta", {}), "robot_q", getattr(image, "source", None))


def arm_mask(view: View, q_arm, pad_px: int = PAD_PX) -> tuple[np.ndarray, np.ndarray]:
    """(grown mask, rendered mask), bool (H, W): the pixels of ``view``'s calibrated camera that the arm at
    ``q_arm`` covers (rendered from the robot model; the base at ``view.X_WB``)."""
    import cv2

    from tbbf_planner.data.render_robot import check_q_arm, robot_label_image

    # the model's base is welded at its origin: render in B, where the camera's pose is the calibration
    core = robot_label_image(view.camera, np.asarray(view.camera.X_BC, float), check_q_arm(q_arm))
    if pad_px > 0 and core.any():
        k = 2 * int(pad_px) + 1
        grown = cv2.dilate(core.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    else:
        grown = core.copy()
    return grown, core


def self_filtered(view: View, q_arm, pad_px: int = PAD_PX) -> View:
    """``view`` as a :class:`FilteredView` with the arm at ``q_arm`` masked (module docstring); ``view``
    itself when ``q_arm`` is None (no joint angles recorded: nothing to filter)."""
    if q_arm is None:
        return view
    grown, core = arm_mask(view, q_arm, pad_px)
    logger.debug("robot self-filter: %d px of the arm (%d with the pad)", int(core.sum()), int(grown.sum()))
    return FilteredView(view.rgb, view.depth, view.camera, view.X_WB, grown, core)


def robot_mask_of(view: View) -> np.ndarray | None:
    """The grown arm mask a view carries (:class:`FilteredView`), or None."""
    return getattr(view, "robot_mask", None)


def arm_as_occluder(height: np.ndarray, view: View) -> np.ndarray:
    """``height`` (m above the table, (H, W)) with the arm's grown margin raised to the arm's height
    nearby (the rendered arm keeps its measured heights): a face beside the arm then borders a higher
    surface, the arm, which hides it (:func:`~tbbf_planner.perception.occlusion.hidden_outline`)."""
    import cv2

    grown, core = robot_mask_of(view), getattr(view, "robot_core", None)
    if grown is None or core is None or not grown.any():
        return height
    k = 4 * PAD_PX + 1
    arm_h = np.where(core & np.isfinite(height), height, -1.0).astype(np.float32)
    near = cv2.dilate(arm_h, np.ones((k, k), np.uint8))
    margin = grown & ~core
    out = height.copy()
    raise_to = np.where(np.isfinite(out), np.maximum(out, near), near)
    out[margin] = raise_to[margin]
    return out
