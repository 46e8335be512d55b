"""The RGB-only path: register objects whose height the demonstration shows, from colour images alone.

Without depth there is no fitted table plane and no height image. What replaces them:

* **the table plane from the calibration**: the table top is the plane z = 0 of W (the scene's
  convention) and the calibrated camera's pose ``X_WC`` places every ray in W;
* **object masks from colour** (:class:`RGBOnlyBackend`): the pixels whose r, g chromaticity (r / (r + g
  + b), g / (r + g + b), times 1000) differs from the table's (the image's median, then the median of
  what is not foreground) by more than ``chroma_tol``; a shadow dims a surface but keeps its
  chromaticity, so hard shadows stay table (a lightness test, ``lightness_tol`` in CIE L units, is off
  by default for that reason); opened and closed, split into connected components, each filled to its convex hull
  (a patch of an object in the table's colour); each is a candidate with no height yet (``height`` 0 and its footprint the mask back-projected onto the table);
* **heights from the demonstration** (:func:`prompt_heights`): at a Grasp keyframe the fingers hold the
  object a little below its top — its top is taken at the TCP's height plus ``GRASP_BELOW_TOP`` (the
  Franka hand holds a tall object at most 1.5 cm below its top); at a Use or Release keyframe with contact
  (the wrist force's largest |F_z| in the segment at least ``CONTACT_FORCE``) the held object's bottom
  rests on the target, so the target's top is the TCP height there minus the TCP's height above the held
  object's bottom at its grasp (the Grasp keyframe's TCP height: the object stood on the table);
* **footprints at a known height** (:func:`at_height`): for a prism of height h standing on the table, a
  point (x, y) belongs to its footprint exactly when its pixel on the table plane and its pixel on the
  plane at h both fall on the object's mask (a point in front of the object sees the table at its foot; a
  point behind it sees past its top). The footprint is sampled on a metric grid, fitted
  (:func:`~tbbf_planner.perception.planar.fit_footprint`), and its pixels at h are the candidate's top
  face (where SIFT looks).

An object whose height the demonstration does not show (a Use without contact) is not registered
without depth; obstacles keep the table back-projection of their masks (it covers their footprint) and
no height.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from tbbf_planner.perception.planar import TablePlane, View, fit_footprint, ray_points
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.segment import Candidate, Segmentation
from tbbf_planner.perception.sensor import check_rgb
from tbbf_planner.therbligs import Therblig

logger = logging.getLogger(__name__)

__all__ = ["GRASP_BELOW_TOP", "CONTACT_FORCE", "RGBOnlyBackend", "prompt_heights", "at_height", "realise"]

#: m: a Grasp's TCP lies this far below the grasped object's top (the Franka hand holds a tall object at
#: most 1.5 cm below its top)
GRASP_BELOW_TOP = 0.012
#: N: a Use / Release segment whose wrist |F_z| reaches this touched its target
CONTACT_FORCE = 4.0
#: m: the metric grid of :func:`at_height`
_GRID = 0.0015


def prompt_heights(prompts: list[Prompt]) -> list[float | None]:
    """The top height (m above the table) each prompt shows of its object, or None (module docstring)."""
    out: list[float | None] = []
    held_z: float | None = None  # the TCP's height above the held object's bottom
    for p in prompts:
        z = float(p.p_WE[2])
        if p.therblig == Therblig.GRASP:
            held_z = z
            out.append(z + GRASP_BELOW_TOP)
        elif held_z is not None and p.contact_force is not None and p.contact_force >= CONTACT_FORCE:
            out.append(max(z - held_z, 0.0))
        else:
            out.append(None)
    return out


@dataclass
class RGBOnlyBackend:
    """Candidates from colour alone (module docstring); a :class:`~tbbf_planner.perception.segment.MaskBackend`."""

    name: str = "rgb_only"
    chroma_tol: float = 30.0
    lightness_tol: float = 200.0
    min_area_px: int = 120
    max_area: float = 0.15

    def segment(self, view: View, *, file: str | None = None) -> Segmentation:
        import cv2

        cam = view.camera
        check_rgb(view.rgb, cam.width_px, cam.height_px, file=file)
        plane = TablePlane.horizontal(0.0)
        blur = cv2.GaussianBlur(view.rgb, (0, 0), 1.2)
        lab = cv2.cvtColor(blur, cv2.COLOR_RGB2LAB).astype(np.float32)
        rgbf = blur.astype(np.float32) + 1.0
        chrom = rgbf[..., :2] / rgbf.sum(axis=-1, keepdims=True)  # r, g chromaticity: a shadow keeps it
        fg = np.zeros(lab.shape[:2], bool)
        for _ in range(2):  # the table's colour: the median of the image, then of what is not foreground
            sel = ~fg[::3, ::3]
            ref_c = np.median(chrom[::3, ::3][sel], axis=0)
            ref_l = float(np.median(lab[::3, ::3, 0][sel]))
            dist = np.linalg.norm(chrom - ref_c, axis=-1) * 1000.0
            fg = (dist > self.chroma_tol) | (np.abs(lab[..., 0] - ref_l) > self.lightness_tol)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        n, labels = cv2.connectedComponents(fg, connectivity=4)
        cands = []
        for k in range(1, n):
            mask = labels == k
            if mask.sum() < self.min_area_px or _table_area(view, plane, mask) > self.max_area:
                continue  # a speck, or no object on a table top (the room beyond the table's edge)
            mask = _hull(mask)
            c = at_height(view, plane, Candidate(0, mask, mask, 0.0, None, _bbox(mask)), 0.0)
            if c is not None:
                c.color_ab = tuple(float(v) for v in lab[..., 1:][mask].mean(axis=0))
                cands.append(c)
        cands.sort(key=lambda c: -c.area_px)
        for i, c in enumerate(cands):
            c.index = i
        return Segmentation(view, plane, np.full(lab.shape[:2], np.nan, np.float32), cands, self.name)


def _table_area(view: View, plane: TablePlane, mask: np.ndarray, step: int = 4) -> float:
    """m^2: the mask's back-projection onto the table, from every ``step``-th pixel (inf off the table)."""
    from tbbf_planner.perception.planar import pixel_areas

    vs, us = np.nonzero(mask[::step, ::step])
    a = pixel_areas(view, plane, np.stack([us * step, vs * step], axis=1).astype(np.float64), 0.0)
    return float(np.sum(a) * step * step) if np.isfinite(a).all() else math.inf


def _hull(mask: np.ndarray) -> np.ndarray:
    """The mask's convex hull: a box or a cylinder is convex in the image, and a patch of its top in the
    table's colour leaves a gap that its side faces' pixels still span."""
    import cv2

    pts = cv2.findNonZero(mask.astype(np.uint8))
    out = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(out, cv2.convexHull(pts), 1)
    return out > 0


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _on_mask(view: View, plane: TablePlane, xy: np.ndarray, h: float,
             mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(whether each point (x, y) on the plane at ``h`` has its pixel on ``mask``, the pixels)."""
    from tbbf_planner.camera import project_points

    n = np.asarray(plane.normal)
    z = (h - plane.offset - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2]
    uv = project_points(view.camera.K, np.linalg.inv(view.X_WC), np.column_stack([xy, z]))
    H, W = mask.shape
    ok = np.isfinite(uv).all(axis=1)
    u = np.where(ok, np.round(np.nan_to_num(uv[:, 0])), -1).astype(int)
    v = np.where(ok, np.round(np.nan_to_num(uv[:, 1])), -1).astype(int)
    inside = ok & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out = np.zeros(len(xy), bool)
    out[inside] = mask[v[inside], u[inside]]
    return out, uv


def at_height(view: View, plane: TablePlane, c: Candidate, h: float) -> Candidate | None:
    """``c`` as a prism of height ``h``: its footprint, and its top face's pixels (module docstring);
    None when nothing of it stands on the table at that height."""
    import cv2

    x0, y0, x1, y1 = c.bbox_px  # the grid covers the box's back-projections at 0 and h
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], dtype=np.float64)
    ext = np.concatenate([ray_points(view, plane, corners, 0.0), ray_points(view, plane, corners, h)])[:, :2]
    if not np.isfinite(ext).all():
        return None
    lo, hi = ext.min(axis=0), ext.max(axis=0)
    step = max(_GRID, math.sqrt(float(np.prod(hi - lo)) / 4e5))  # at most about 400 000 points
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    keep, uv = _on_mask(view, plane, xy, 0.0, c.mask)
    if h > 1e-4:
        onh, uv = _on_mask(view, plane, xy, h, c.mask)
        keep = keep & onh
    if keep.sum() < 20:
        return None
    fp = fit_footprint(xy[keep], np.full(int(keep.sum()), step * step))
    top = np.zeros(c.mask.shape, np.uint8)
    px = np.round(uv[keep]).astype(int)
    top[px[:, 1], px[:, 0]] = 1
    top = cv2.morphologyEx(top, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
    return Candidate(c.index, c.mask, top & c.mask, float(h), fp, c.bbox_px, c.color_ab)


def realise(seg: Segmentation, h: float) -> Segmentation:
    """``seg`` (RGB-only) with every candidate taken as a prism of height ``h`` (:func:`at_height`; those
    that cannot be are dropped)."""
    cands = [at_height(seg.view, seg.plane, c, h) for c in seg.candidates]
    return replace(seg, candidates=[c for c in cands if c is not None])

