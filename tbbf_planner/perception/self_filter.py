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

The arm is rendered with its depth, so the mask holds only what is the arm or behind it: a pixel whose
MEASURED depth is nearer than the arm's nearest rendered depth within :data:`DEPTH_REACH_PX` by more
than :data:`FRONT_MARGIN` is something standing between the camera and the arm (a bottle's cap in front
of the arm's base) and stays in the scene. The nearest depth around it, not the pixel's own, so that a
calibration error that moves a link's outline over another link farther away (or over the table) keeps
the nearer link masked. A view without depth masks the whole rendered arm.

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

__all__ = ["PAD_PX", "FRONT_MARGIN", "DEPTH_REACH_PX", "FilteredView", "arm_mask", "self_filtered", "demo_robot_q",
           "image_robot_q", "robot_mask_of", "arm_as_occluder"]

#: px: the arm's rendered mask is grown by this much (calibration error, blur, depth holes at its edge)
PAD_PX = 5
#: m: a pixel measured nearer than the arm's rendered depth (the nearest within :data:`DEPTH_REACH_PX`) by
#: more than this is in front of the arm, not the arm: the sensor's depth noise on the arm (1.2 mm x z^2
#: at z up to 1.6 m: sigma up to 3.1 mm, 4 sigma 12 mm, plus 1 mm quantisation) and the calibration
#: error's change of the depth along a ray (a 5 mm shift per axis, up to 9 mm; a 1-degree turn, tan(1 deg)
#: x the lateral offset, up to 7 mm within 0.4 m of the optical axis) add up to about 29 mm
FRONT_MARGIN = 0.03
#: px: the arm's depth a pixel is compared with is the nearest the render has within this many pixels:
#: a calibration turn moves the arm's image by fx x the angle (460 px/rad: 8 px a degree, 24 px at the
#: benchmark's large fault of 3 degrees), so a pixel of the real arm is compared with the same link's
#: rendered depth (or a nearer one), never only with a farther link or the table behind
DEPTH_REACH_PX = 25


@dataclass(frozen=True, eq=False)
class FilteredView(View):
    """A :class:`~tbbf_planner.perception.planar.View` with the arm's pixels (``robot_mask``, bool (H, W),
    grown by the pad) that the perception leaves out; ``robot_core`` the mask before growing;
    ``robot_reach`` the pixels within :data:`DEPTH_REACH_PX` of the rendered arm not clearly in front of
    it, which a larger calibration error than the pad allows for could still show the arm at (no object
    the segmenter gave no candidate is taken from there:
    :func:`~tbbf_planner.perception.obstacles.orphan_obstacles`)."""

    robot_mask: np.ndarray | None = None
    robot_core: np.ndarray | None = None
    robot_reach: np.ndarray | None = None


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


def arm_mask(view: View, q_arm, pad_px: int = PAD_PX,
             front_margin: float = FRONT_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """(grown mask, rendered mask), bool (H, W): the pixels of ``view``'s calibrated camera that the arm at
    ``q_arm`` covers (rendered from the robot model; the base at ``view.X_WB``), the first grown by
    ``pad_px``; neither holds a pixel ``view``'s depth measures nearer than the arm around it by more than
    ``front_margin`` (module docstring); without depth, every pixel the arm covers is masked."""
    return _arm_masks(view, q_arm, pad_px, front_margin)[:2]


def _arm_masks(view: View, q_arm, pad_px: int, front_margin: float):
    """:func:`arm_mask`'s two masks and the reach mask (:class:`FilteredView`'s ``robot_reach``)."""
    import cv2

    from tbbf_planner.data.render_robot import check_q_arm, robot_depth_image

    # the model's base is welded at its origin: render in B, where the camera's pose is the calibration
    core, z_arm = robot_depth_image(view.camera, np.asarray(view.camera.X_BC, float), check_q_arm(q_arm))
    k, r = 2 * int(max(pad_px, 0)) + 1, 2 * int(DEPTH_REACH_PX) + 1
    ball, wide = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (n, n)) for n in (k, r))
    if not core.any():
        return core.copy(), core, core.copy()
    grown = cv2.dilate(core.astype(np.uint8), ball) > 0 if pad_px > 0 else core.copy()
    reach = cv2.dilate(core.astype(np.uint8), wide) > 0
    if view.depth is not None:
        near = cv2.erode(z_arm, wide)  # the arm's nearest rendered depth within the reach
        z = np.asarray(view.depth, np.float32)
        with np.errstate(invalid="ignore"):
            front = reach & np.isfinite(z) & (z < near - float(front_margin))
        if front.any():
            logger.debug("robot self-filter: %d px in front of the arm kept", int((front & grown).sum()))
            grown, core, reach = grown & ~front, core & ~front, reach & ~front
    return grown, core, reach


def self_filtered(view: View, q_arm, pad_px: int = PAD_PX) -> View:
    """``view`` as a :class:`FilteredView` with the arm at ``q_arm`` masked (module docstring); ``view``
    itself when ``q_arm`` is None (no joint angles recorded: nothing to filter)."""
    if q_arm is None:
        return view
    grown, core, reach = _arm_masks(view, q_arm, pad_px, FRONT_MARGIN)
    logger.debug("robot self-filter: %d px of the arm (%d with the pad)", int(core.sum()), int(grown.sum()))
    return FilteredView(view.rgb, view.depth, view.camera, view.X_WB, grown, core, reach)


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
