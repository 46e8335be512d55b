"""Object candidates in one RGB-D view: the :class:`MaskBackend` interface and its classical default.

A mask backend turns a :class:`~tbbf_planner.perception.planar.View` into a :class:`Segmentation`: the
table plane, a height image (m above the plane) and the object :class:`Candidate` s, each a mask of its
visible pixels, the part of it that is its top face, the top face's height and its metric footprint. A
trained detector implements the same interface (``name`` and ``segment(view)``); the registration only
uses what the interface returns.

:class:`ClassicalBackend` (the default; no learned weights): **classical backend** —

1. the table plane from depth: RANSAC on a subsample of the depth points in W (3-point planes whose
   normal is within ``max_tilt`` of W's z, inliers within ``plane_tol``), refined by least squares on the
   inliers;
2. every pixel's height above that plane; foreground is what stands more than ``min_height`` above it,
   or what lies on it (|height| < ``flat_tol``) in a colour the table does not have (chroma distance in
   CIE Lab from the table's robust colour model, for sheets such as paper that depth alone cannot see,
   and a chromaticity the table does not have, so a shadow on the table is not a sheet);
3. the foreground split at height edges (a jump of more than ``edge_jump`` between neighbours), its
   connected components, the split pixels handed back to their neighbouring component;
4. per component: its top faces — flat plateaus of the (median-filtered) height, each a compact region
   within ``top_tol`` of a height level (side faces are ramps and form none; the whole component for a
   thin object) — one candidate per face (a sheet touching a taller box becomes two), each face's
   height (median) and footprint fitted on the plane at that height
   (:func:`~tbbf_planner.perception.planar.fit_footprint`, pixels weighted by the area they cover).

With a robot self-filter (:class:`~tbbf_planner.perception.self_filter.FilteredView`) the arm's pixels
are never foreground, and its margin counts as a higher surface next to the faces it hides.

This backend needs depth: a view without it gets a named error (:func:`~tbbf_planner.perception.sensor.check_depth`).
Steps 2 (colour foreground) and 4 (footprint on the plane at a given height) are what an RGB-only backend
reuses, with the calibrated table plane and heights from elsewhere (the TCP height at a Grasp or Use).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.planar import Footprint2D, TablePlane, View, fit_footprint, pixel_areas, ray_points
from tbbf_planner.perception.sensor import check_depth, check_rgb

logger = logging.getLogger(__name__)

__all__ = ["Candidate", "Segmentation", "MaskBackend", "ClassicalBackend"]


@dataclass(eq=False)
class Candidate:
    """One object seen in a view.

    Attributes:
        index: its number in the view (0-based, by decreasing area).
        mask: bool (H, W), its visible pixels.
        top_mask: bool (H, W), the pixels of its top face.
        height: m, the top face's height above the table plane.
        footprint: the top face's footprint on the plane at ``height``.
        bbox_px: (x0, y0, x1, y1) of ``mask``, x1 / y1 exclusive.
        color_ab: mean CIE Lab chroma (a, b) of the top face (0..255 scale, 128 neutral): its colour,
            little changed by the light's brightness.
    """

    index: int
    mask: np.ndarray
    top_mask: np.ndarray
    height: float
    footprint: Footprint2D
    bbox_px: tuple[int, int, int, int]
    color_ab: tuple[float, float] = (128.0, 128.0)

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())

    def summary(self) -> dict:
        return {"candidate": self.index, "height": self.height, "bbox_px": list(self.bbox_px),
                "area_px": self.area_px, "footprint": self.footprint.to_dict(), "color_ab": list(self.color_ab)}


@dataclass(eq=False)
class Segmentation:
    """What a backend saw in a view: the table plane, heights above it (NaN where no depth) and candidates."""

    view: View
    plane: TablePlane
    height: np.ndarray
    candidates: list[Candidate] = field(default_factory=list)
    backend: str = ""
    _hidden: dict = field(default_factory=dict, repr=False)

    def hidden_fraction(self, c: Candidate) -> float:
        """The share of ``c``'s top-face outline this view does not show (hidden by a nearer, higher
        surface or cut by the image border: :func:`~tbbf_planner.perception.occlusion.hidden_fraction`),
        computed once per candidate."""
        from tbbf_planner.perception.occlusion import hidden_fraction

        if id(c) not in self._hidden:
            self._hidden[id(c)] = (c, hidden_fraction(c.top_mask, self.height, c.height))
        return self._hidden[id(c)][1]


class MaskBackend(Protocol):
    """The interface a mask backend (classical, or a trained detector) implements."""

    name: str

    def segment(self, view: View) -> Segmentation:
        """The table plane, the height image and the object candidates of ``view``."""
        ...


@dataclass
class ClassicalBackend:
    """The classical backend: table plane by RANSAC on depth, height above it, components (module docstring).

    All lengths in m; ``seed`` seeds the RANSAC. A top face is the pixels from ``top_below`` under its
    plateau's height to ``top_tol`` above it (smoothed heights): the narrower side below leaves out the top
    of the side faces, which would shift the face towards the camera.
    """

    name: str = "classical"
    min_height: float = 0.006
    flat_tol: float = 0.006
    chroma_tol: float = 14.0
    #: the least distance in chromaticity (r, g over r + g + b) from the table's of a flat foreground pixel
    chromaticity_tol: float = 0.03
    plane_tol: float = 0.005
    max_tilt_deg: float = 12.0
    ransac_iters: int = 150
    edge_jump: float = 0.012
    top_tol: float = 0.0035
    top_below: float = 0.0015
    min_area_px: int = 120
    seed: int = 0

    def segment(self, view: View, *, file: str | None = None) -> Segmentation:
        """Segment ``view`` (module docstring). Raises :class:`ValidationError` for unusable images."""
        from tbbf_planner.perception.self_filter import robot_mask_of

        view, plane, height = self.height_image(view, file=file)
        fg, ab = self._foreground(view.rgb, height, robot_mask_of(view))
        labels = self._components(fg, height)
        cands = []
        n_lab = int(labels.max())
        if n_lab:
            counts = np.bincount(labels.ravel(), minlength=n_lab + 1)
            for k in np.flatnonzero(counts >= self.min_area_px):
                if k == 0:
                    continue
                for c in self._candidates(view, plane, height, labels, int(k)):
                    c.color_ab = tuple(float(v) for v in ab[c.top_mask].mean(axis=0))
                    cands.append(c)
        cands.sort(key=lambda c: -c.area_px)
        for i, c in enumerate(cands):
            c.index = i
        return Segmentation(view, plane, height, cands, self.name)

    def height_image(self, view: View, *, file: str | None = None) -> tuple[View, TablePlane, np.ndarray]:
        """Steps 1-2's geometry: ``(view, plane, height)`` — the view with its depth checked, the table
        plane fitted to it and every pixel's height above it (m, NaN without depth). Raises
        :class:`ValidationError` for an unusable colour or depth image."""
        cam = view.camera
        check_rgb(view.rgb, cam.width_px, cam.height_px, file=file)
        depth = check_depth(view.depth, cam.width_px, cam.height_px, file=file)
        view = dataclasses.replace(view, depth=depth)  # (a FilteredView keeps its arm mask)
        p_W, valid = view.points_W()
        plane = self.fit_plane(p_W, valid, file=file)
        height = np.where(valid, plane.height(p_W), np.nan).astype(np.float32)
        from tbbf_planner.perception.self_filter import arm_as_occluder

        return view, plane, arm_as_occluder(height, view)  # the arm's margin: as high as the arm next to it

    # ---------------------------------------------------------------------------------------------------
    def fit_plane(self, p_W: np.ndarray, valid: np.ndarray, *, file: str | None = None) -> TablePlane:
        """RANSAC plane through the depth points, its normal near W's z; refined on its inliers."""
        rng = np.random.default_rng(self.seed)
        pts = p_W[::4, ::4][valid[::4, ::4]]
        if len(pts) < 100:
            raise ValidationError(f"{len(pts)} depth points", file=file, field="depth",
                                  expected="a depth image of a table")
        cos_tilt = np.cos(np.radians(self.max_tilt_deg))
        idx = rng.integers(0, len(pts), size=(self.ransac_iters, 3))
        a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
        normals = np.cross(b - a, c - a)
        norm = np.linalg.norm(normals, axis=1)
        ok = norm > 1e-9
        normals = normals[ok] / norm[ok, None]
        normals *= np.sign(normals[:, 2:3] + 1e-12)
        keep = normals[:, 2] >= cos_tilt
        normals, offsets = normals[keep], -np.einsum("ij,ij->i", normals[keep], a[ok][keep])
        counts = (np.abs(pts @ normals.T + offsets) < self.plane_tol).sum(axis=0) if len(normals) else np.zeros(0)
        best_n = int(counts.max()) if len(counts) else -1
        best = (normals[int(np.argmax(counts))], float(offsets[int(np.argmax(counts))])) if len(counts) else None
        if best is None or best_n < 0.15 * len(pts):
            raise ValidationError(f"no table plane in the depth image (best plane holds {max(best_n, 0)} of "
                                  f"{len(pts)} points)", file=file, field="depth",
                                  expected="a view of the table top from the calibrated camera")
        n, d = best
        inl = pts[np.abs(pts @ n + d) < self.plane_tol]
        c = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - c, full_matrices=False)
        n = vt[2] if vt[2, 2] > 0 else -vt[2]
        d = -float(n @ c)
        frac = float((np.abs(pts @ n + d) < self.plane_tol).mean())
        return TablePlane(tuple(float(v) for v in n), d, frac)

    def _foreground(self, rgb: np.ndarray, height: np.ndarray,
                    exclude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The foreground mask (never in ``exclude``: the robot self-filter's arm) and the image's Lab
        chroma (H, W, 2)."""
        import cv2

        tall = height > self.min_height
        flat = np.abs(height) < self.flat_tol
        lab = cv2.cvtColor(cv2.GaussianBlur(rgb, (0, 0), 1.2), cv2.COLOR_RGB2LAB).astype(np.float32)
        ab = lab[..., 1:]
        table_ab = ab[::3, ::3][flat[::3, ::3]]
        if len(table_ab) > 100:
            med = np.median(table_ab, axis=0)
            dist = np.linalg.norm(ab - med, axis=-1)
            spread = float(np.median(np.linalg.norm(table_ab - med, axis=-1))) * 1.4826
            odd = flat & (dist > max(self.chroma_tol, 4.0 * spread))
            # ... and in a chromaticity the table does not have (r, g, b over their sum: the same under
            # any brightness of the same light, so a shadow on the table, which darkens it and shifts
            # its Lab chroma, is no sheet)
            blur = cv2.GaussianBlur(rgb, (0, 0), 1.2).astype(np.float32) + 1.0
            rg = blur[..., :2] / blur.sum(axis=-1, keepdims=True)
            table_rg = rg[::3, ::3][flat[::3, ::3]]
            med_rg = np.median(table_rg, axis=0)
            spread_rg = float(np.median(np.linalg.norm(table_rg - med_rg, axis=-1))) * 1.4826
            odd &= np.linalg.norm(rg - med_rg, axis=-1) > max(self.chromaticity_tol, 4.0 * spread_rg)
            # a chroma blob must be a sizeable region: open it to drop the table's grain
            odd = cv2.morphologyEx(odd.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8)) > 0
        else:
            odd = np.zeros_like(tall)
        fg = (tall | odd).astype(np.uint8)
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        return (fg > 0) if exclude is None else (fg > 0) & ~exclude, ab

    def _components(self, fg: np.ndarray, height: np.ndarray) -> np.ndarray:
        """Connected components of ``fg`` after cutting it at height edges; cut pixels rejoin a neighbour."""
        import cv2

        h = np.nan_to_num(height, nan=0.0).astype(np.float32)
        hi = cv2.dilate(h, np.ones((3, 3), np.uint8))
        lo = cv2.erode(h, np.ones((3, 3), np.uint8))
        edge = ((hi - lo) > self.edge_jump) & (h > self.min_height)
        core = fg & ~edge
        n, labels = cv2.connectedComponents(core.astype(np.uint8), connectivity=4)
        lab = labels.astype(np.int32)
        for _ in range(3):  # hand the cut pixels back to their neighbours
            grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int32)
            take = fg & (lab == 0) & (grown > 0)
            lab[take] = grown[take]
        return lab

    def _candidates(self, view: View, plane: TablePlane, height_full: np.ndarray, labels: np.ndarray,
                    k: int) -> list[Candidate]:
        """The candidates of component ``k`` of ``labels`` (worked on in its bounding box): one per top face
        (:meth:`_top_faces`); a component holding several (a sheet touching a taller box) is shared between
        them, each pixel going to the nearest face."""
        import cv2

        full = labels == k
        rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
        x0, y0, x1, y1 = int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1
        mask, height = full[y0:y1, x0:x1], height_full[y0:y1, x0:x1]
        hs = height[mask]
        hs = hs[np.isfinite(hs)]
        if len(hs) < 0.3 * mask.sum():
            return []
        faces = self._top_faces(mask, height, hs)
        if len(faces) > 1:  # each pixel of the component to its nearest face
            seeds = np.zeros(mask.shape, np.uint8)
            for i, (top, _) in enumerate(faces):
                seeds[top] = i + 1
            _, near = cv2.distanceTransformWithLabels((seeds == 0).astype(np.uint8), cv2.DIST_L2, 3,
                                                      labelType=cv2.DIST_LABEL_PIXEL)
            lut = np.zeros(int(near.max()) + 1, np.uint8)
            lut[near[seeds > 0]] = seeds[seeds > 0]
            assign = lut[near]
        out = []
        for i, (top, h) in enumerate(faces):
            part = mask if len(faces) == 1 else mask & (assign == i + 1)
            c = self._candidate(view, plane, part, top, h, (x0, y0, x1, y1), full.shape)
            if c is not None:
                out.append(c)
        return out

    def _top_faces(self, mask: np.ndarray, height: np.ndarray, hs: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """(top-face mask, height) of each flat plateau of a component, highest first. A plateau is a
        height level (2-mm bins) holding a compact region (it survives a 5x5 erosion): side faces are
        ramps and leave none. A component lower than ``min_height`` is one thin face."""
        import cv2

        if float(np.percentile(hs, 90)) < self.min_height:
            return [(mask.copy(), max(float(np.median(hs)), 0.0))]
        sm = _smoothed(height)
        vals = sm[mask & (sm > self.min_height)]
        bins = np.arange(self.min_height, float(vals.max()) + 0.004, 0.002)
        counts, edges = np.histogram(vals, bins=bins)
        faces: list[tuple[np.ndarray, float]] = []
        taken = np.zeros(mask.shape, bool)
        kernel = np.ones((5, 5), np.uint8)
        for j in np.argsort(-counts):
            if counts[j] < 0.5 * self.min_area_px:
                break
            level = 0.5 * (edges[j] + edges[j + 1])
            top = mask & ~taken & (np.abs(sm - level) < self.top_tol)
            if top.sum() < 0.5 * self.min_area_px:
                continue
            level = float(np.median(sm[top]))  # the plateau's height; a narrower band below it keeps
            top = mask & ~taken & (sm > level - self.top_below) & (sm < level + self.top_tol)  # side faces out
            core = cv2.erode(top.astype(np.uint8), kernel) > 0
            if core.sum() < max(30, 0.25 * top.sum()):
                continue
            top = _fill_holes(top, mask & ~taken)
            faces.append((top, float(np.median(height[top & np.isfinite(height)]))))
            taken |= cv2.dilate(top.astype(np.uint8), kernel) > 0
        if not faces:  # no plateau: the top rim of whatever it is
            h_top = float(np.percentile(hs, 90))
            top = _fill_holes(mask & (np.abs(sm - h_top) < self.top_tol), mask)
            faces = [(top, float(np.median(height[top & np.isfinite(height)])) if top.any() else h_top)]
        return sorted(faces, key=lambda f: -f[1])

    def _candidate(self, view: View, plane: TablePlane, mask: np.ndarray, top: np.ndarray, h: float,
                   box: tuple[int, int, int, int], shape: tuple[int, int]) -> Candidate | None:
        """A candidate from its mask and top face (both in the crop ``box`` of the image), or None if small."""
        x0, y0, _, _ = box
        vs, us = np.nonzero(top)
        if len(us) < 0.5 * self.min_area_px or mask.sum() < self.min_area_px:
            return None
        uv = np.stack([us + x0, vs + y0], axis=1).astype(np.float64)
        pts = ray_points(view, plane, uv, h)
        w = pixel_areas(view, plane, uv, h)
        ok = np.isfinite(pts).all(axis=1) & np.isfinite(w)
        fp = fit_footprint(_plane_xy(pts[ok], plane), w[ok])
        full, top_full = np.zeros(shape, bool), np.zeros(shape, bool)
        full[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]] = mask
        top_full[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]] = top
        rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
        bbox = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        return Candidate(0, full, top_full, h, fp, bbox)


def _plane_xy(p_W: np.ndarray, plane: TablePlane) -> np.ndarray:
    """x, y of points in W (the plane is close to horizontal; its tilt is well below a degree for a
    calibrated camera, so W's x, y are the plane's coordinates to within cos(tilt))."""
    return p_W[:, :2]


def _smoothed(height: np.ndarray) -> np.ndarray:
    """``height`` median-filtered over 5x5 pixels (noise down about 3x; NaN read as far below the table)."""
    import cv2

    h = np.nan_to_num(height, nan=-1.0).astype(np.float32)
    return cv2.medianBlur(h, 5)


def _fill_holes(top: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``top`` with its small holes (dropouts, noise) closed, inside ``mask``."""
    import cv2

    t = cv2.morphologyEx(top.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
    return t & mask
