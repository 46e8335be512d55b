"""Which part of a top face's outline a view does not show: hidden by something nearer the camera, or cut
by the image's border.

The camera looks down on the table, so every ray descends as it leaves the camera. A pixel next to a top
face whose surface stands HIGHER than that face was hit before the ray could reach the face's height: the
surface there is nearer the camera and hides whatever of the face lies behind it. A top face has nothing
of its own above it, so such neighbours are occluders (another object, or a taller part of the same one).
The hidden fraction of a face is the share of its outline pixels that have such a neighbour within
``reach_px`` pixels, or lie on the image's border; its visible area is then only a lower bound of its
true area (:func:`hidden_fraction`).

:func:`fit_circle_radius` places a disc of a known radius on the outline pixels that ARE seen (a cylinder
whose top the demonstration showed whole): the centroid of a partly hidden disc lies off its centre,
towards the part that is seen.

:func:`hiding_places` says, for an object no candidate of a view matches, which taller objects of that
view could hide its top face: the region of the plane at the face's height that lies behind them from
the camera, and the pieces of a face at that height seen along their edges (too small to be candidates).
"""

from __future__ import annotations

import numpy as np

__all__ = ["hidden_outline", "hidden_fraction", "fit_circle_radius", "rim_centre", "rect_pose", "hiding_places"]

#: m: a neighbour this much higher than a top face hides it (well above depth noise on a top face)
HIGHER_BY = 0.01
#: m: the median distance of the seen rim from a fitted disc's circle above which the fit is refused
RIM_TOL = 0.003
#: px: how far from the face's outline a higher neighbour counts (depth holes line the edges of objects)
REACH_PX = 4
#: a taller object could hide a face when the plane at the face's height behind it holds this share of the face
HIDE_SHARE = 0.5
#: m: pixels this close to a face's height (raw depth) are pieces of a face at that height
PIECE_TOL = 0.004


def hidden_outline(top_mask: np.ndarray, height_img: np.ndarray, top_height: float, *,
                   higher_by: float = HIGHER_BY, reach_px: int = REACH_PX) -> tuple[np.ndarray, np.ndarray]:
    """(outline, hidden): bool images of the face's outline pixels (its outer contour: holes in a face
    are dropouts or texture, not its edge) and of those among them that border a
    higher surface (within ``reach_px``) or the image's border (module docstring). NaN heights (no
    depth) are never higher."""
    import cv2

    top = top_mask.astype(np.uint8)
    contours, _ = cv2.findContours(top, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = np.zeros(top.shape, np.uint8)
    cv2.drawContours(outline, contours, -1, 1, 1)
    outline = outline.astype(bool) & top.astype(bool)
    h = np.nan_to_num(np.asarray(height_img, dtype=np.float32), nan=-1.0)
    higher = (h > top_height + higher_by) & ~top.astype(bool)
    k = 2 * int(reach_px) + 1
    near = cv2.dilate(higher.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    border = np.zeros_like(outline)
    border[:reach_px, :] = border[-reach_px:, :] = True
    border[:, :reach_px] = border[:, -reach_px:] = True
    return outline, outline & (near | border)


def hidden_fraction(top_mask: np.ndarray, height_img: np.ndarray, top_height: float, **kw) -> float:
    """The share (0..1) of the face's outline pixels that are hidden (:func:`hidden_outline`); 0 for an
    empty face."""
    outline, hidden = hidden_outline(top_mask, height_img, top_height, **kw)
    n = int(outline.sum())
    return float(hidden.sum()) / n if n else 0.0


def fit_circle_radius(xy: np.ndarray, radius: float, start: np.ndarray, *, iters: int = 30) -> np.ndarray:
    """The centre (2,) of the circle of ``radius`` nearest (least squares of |p - c| - radius) to the points
    ``xy`` (n, 2) of its rim, by Gauss-Newton from ``start``."""
    c = np.asarray(start, dtype=np.float64).copy()
    for _ in range(iters):
        d = xy - c
        r = np.hypot(d[:, 0], d[:, 1])
        ok = r > 1e-9
        J = -d[ok] / r[ok, None]  # d(r_i - radius) / dc
        res = r[ok] - radius
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c += step
        if float(np.hypot(*step)) < 1e-7:
            break
    return c


def rim_centre(seg, c, radius: float, *, min_points: int = 12) -> tuple[float, float] | None:
    """The centre (x, y in W, m) of a disc of ``radius`` fitted to the outline pixels of candidate ``c``'s
    top face that ``seg``'s view shows (the hidden ones left out, :func:`hidden_outline`), on the plane at
    the face's height; None when fewer than ``min_points`` are seen or the fit lands further than
    ``radius`` from the visible face's centroid or its seen rim points lie further than
    max(:data:`RIM_TOL`, radius / 10) from the circle (median): the seen rim is not that disc's."""
    xy = _seen_outline_xy(seg, c, min_points)
    if xy is None:
        return None
    start = np.array([c.footprint.x, c.footprint.y])
    centre = fit_circle_radius(xy, radius, start)
    off = np.abs(np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) - radius)
    keep = off <= max(RIM_TOL, 2.0 * float(np.median(off)))  # once more without the outliers (a notch)
    if min_points <= keep.sum() < len(xy):
        xy = xy[keep]
        centre = fit_circle_radius(xy, radius, centre)
    if not np.isfinite(centre).all() or float(np.hypot(*(centre - start))) > radius:
        return None
    off = np.abs(np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) - radius)
    if float(np.median(off)) > max(RIM_TOL, 0.1 * radius):  # the seen rim is not a circle of that radius
        return None
    return float(centre[0]), float(centre[1])


def _seen_outline_xy(seg, c, min_points: int) -> np.ndarray | None:
    """The outline pixels of candidate ``c``'s top face that the view shows (:func:`hidden_outline`) on the
    plane at the face's height (x, y in W, m), or None when fewer than ``min_points`` are seen."""
    from tbbf_planner.perception.planar import ray_points

    outline, hidden = hidden_outline(c.top_mask, seg.height, c.height)
    vs, us = np.nonzero(outline & ~hidden)
    if len(us) < min_points:
        return None
    p = ray_points(seg.view, seg.plane, np.stack([us, vs], axis=1).astype(np.float64), c.height)
    xy = p[np.isfinite(p).all(axis=1), :2]
    return xy if len(xy) >= min_points else None


def _seen_rim(seg, c, min_points: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(seen outline points, all top-face points) of candidate ``c`` on the plane at its height (x, y in
    W, m; the face subsampled every other pixel), or None when fewer than ``min_points`` are seen."""
    from tbbf_planner.perception.planar import ray_points

    xy = _seen_outline_xy(seg, c, min_points)
    if xy is None:
        return None
    tv, tu = np.nonzero(c.top_mask[::2, ::2])
    q = ray_points(seg.view, seg.plane, np.stack([tu * 2, tv * 2], axis=1).astype(np.float64), c.height)
    face = q[np.isfinite(q).all(axis=1), :2]
    return xy, face


def _rect_residuals(params: np.ndarray, xy: np.ndarray, face: np.ndarray, half: tuple[float, float]) -> np.ndarray:
    """Distances of the seen rim points to the boundary of the rectangle ``params`` = (x, y, yaw) of
    half-sides ``half``, and how far each face point lies outside it."""
    cx, cy, th = params
    c, s = np.cos(th), np.sin(th)
    a, b = half

    def local(p):
        d = p - (cx, cy)
        return np.abs(d @ np.array([c, s])), np.abs(d @ np.array([-s, c]))

    u, v = local(xy)
    ox, oy = np.maximum(u - a, 0.0), np.maximum(v - b, 0.0)
    inside = (ox == 0.0) & (oy == 0.0)
    rim = np.where(inside, np.minimum(a - u, b - v), np.hypot(ox, oy))
    fu, fv = local(face)
    out = np.hypot(np.maximum(fu - a, 0.0), np.maximum(fv - b, 0.0))
    return np.concatenate([rim, out])


def rect_pose(seg, c, length: float, width: float, yaw0: float, *, min_points: int = 12
              ) -> tuple[float, float, float] | None:
    """(x, y, yaw) of the rectangle of sides ``length`` x ``width`` (yaw: the direction of the length)
    fitted to the outline pixels of candidate ``c``'s top face that ``seg``'s view shows, holding every
    pixel of the face (robust least squares from the seen face's centroid, the sides along ``yaw0`` or
    across it); None when fewer than ``min_points`` are seen, the fit's seen rim lies further than
    max(:data:`RIM_TOL`, width / 10) from its sides (median) or it lands further than half the length
    from the seen centroid."""
    from scipy.optimize import least_squares

    seen = _seen_rim(seg, c, min_points)
    if seen is None:
        return None
    xy, face = seen
    half = (length / 2.0, width / 2.0)
    start = np.array([c.footprint.x, c.footprint.y])
    best = None
    for th0 in (yaw0, yaw0 + np.pi / 2):
        fit = least_squares(_rect_residuals, np.array([start[0], start[1], th0]), args=(xy, face, half),
                            loss="soft_l1", f_scale=RIM_TOL)
        if best is None or fit.cost < best.cost:
            best = fit
    x, y, th = best.x
    rim = _rect_residuals(best.x, xy, face[:0], half)
    if float(np.median(np.abs(rim))) > max(RIM_TOL, 0.1 * width) or np.hypot(x - start[0], y - start[1]) > half[0]:
        return None
    return float(x), float(y), float(th)


def hiding_places(seg, height: float, area: float, *, skip: frozenset[int] = frozenset(), part_tol: float = 0.0,
                  taken: frozenset[int] = frozenset()) -> list[dict]:
    """Where in ``seg``'s view a top face of ``height`` (m) and ``area`` (m^2) could lie hidden: one entry
    per group of touching candidates (one object seen as several faces, or objects side by side; those in
    ``skip`` left out) whose tops stand higher than the face by :data:`HIGHER_BY`, with ``candidates``
    (their indices), ``hidden_area`` (m^2: the plane at the face's height behind their higher pixels, less
    their own footprints) and ``pieces_px`` (pixels of no candidate within :data:`REACH_PX` of their
    higher pixels whose height is the face's to :data:`PIECE_TOL`: the slivers of a face they hide
    almost all of, or any other surface passing that height) and ``parts`` (the other candidates, not in
    ``taken``, whose top lies within ``part_tol`` of the face's height and within :data:`REACH_PX` of their
    higher pixels: pieces big enough to be candidates, too small for the face). Only groups whose
    ``hidden_area`` holds :data:`HIDE_SHARE` of ``area`` are listed, most pieces first (pixels, the parts'
    top pixels included; then most hidden area)."""
    import cv2

    from tbbf_planner.perception.planar import pixel_areas

    h = np.nan_to_num(np.asarray(seg.height, dtype=np.float32), nan=-1.0)
    any_cand = np.zeros(h.shape, bool)
    for c in seg.candidates:
        any_cand |= c.mask
    pieces = (np.abs(h - height) < PIECE_TOL) & ~any_cand
    tall = [c for c in seg.candidates if c.index not in skip and c.height > height + HIGHER_BY]
    grow = np.ones((5, 5), np.uint8)
    grown = {c.index: cv2.dilate(c.mask.astype(np.uint8), grow) > 0 for c in tall}
    groups: list[list] = []
    for c in tall:  # union of the groups it touches
        touching = [g for g in groups if any((grown[c.index] & o.mask).any() for o in g)]
        merged = [c] + [o for g in touching for o in g]
        groups = [g for g in groups if all(g is not t for t in touching)] + [merged]
    k = 2 * REACH_PX + 1
    out = []
    for g in groups:
        higher = np.zeros(h.shape, bool)
        for c in g:
            higher |= c.mask & (h > height + HIGHER_BY)
        vs, us = np.nonzero(higher)
        behind = float(np.nansum(pixel_areas(seg.view, seg.plane, np.stack([us, vs], axis=1).astype(np.float64),
                                             height)))
        hidden_area = behind - sum(c.footprint.area for c in g)
        if hidden_area < HIDE_SHARE * area:
            continue
        near = cv2.dilate(higher.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        in_g = {c.index for c in g}
        parts = [c for c in seg.candidates if c.index not in in_g and c.index not in taken
                 and abs(c.height - height) <= part_tol and (c.top_mask & near).any()]
        out.append({"candidates": sorted(in_g), "hidden_area": hidden_area, "pieces_px": int((pieces & near).sum()),
                    "parts": sorted(c.index for c in parts), "_px": sum(int(c.top_mask.sum()) for c in parts)})
    out.sort(key=lambda e: (-(e["pieces_px"] + e["_px"]), -e["hidden_area"]))
    return [{k: v for k, v in e.items() if k != "_px"} for e in out]
