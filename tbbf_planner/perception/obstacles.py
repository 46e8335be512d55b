"""Perceived obstacles made into a layout the planner accepts: overlapping fits merged into one.

The registration fits each candidate of the new image that no prompt names with a box or a disc
(:class:`~tbbf_planner.perception.result.Obstacle`). One object can give several candidates (a bottle's
body and its cap of another colour; two objects that touch), and their fits then overlap on the table,
which a problem's layout check refuses (two solid objects cannot share the table). For the planner an
obstacle is a volume to keep out of, so overlapping fits are merged into one obstacle whose footprint is
the smallest rectangle around both (``cv2.minAreaRect`` of their corners), as tall as the taller, and
whose parts (:attr:`~tbbf_planner.perception.result.Obstacle.parts`) are the fits' own prisms (those
inside another dropped): the planner keeps clear of the parts, so a pen holder seen as its tray and its
two pens is a 3-cm tray with two pens on it, not a block of the tray's footprint as tall as the taller
pen, and no collision the separate fits would have caught is lost. Merging repeats until no two obstacles
overlap by more than ``tolerance``.

What an obstacle covers (:func:`covering_obstacles`): the candidate's top face is fitted for a task
object's pose, but an obstacle must hold the whole object, and clutter is often wider below its top (toy
blocks on a larger block, a pen holder's base) or slanted (a photo frame's leaning panel, whose top is a
narrow strip). So an obstacle's footprint is the smaller (in area) of the minimum-area rectangle and the
smallest circle around the depth points of the object's pixels that the view shows, grown by half a
pixel's spacing, and its height is the highest of their heights after a 5x5 median filter, at least the
top face's. Where every such point lies within :data:`TOP_EXPLAINS` of the top face's fit (a box, a
can: a prism under its top face), the fit is kept: it is not grown by the depth noise's extremes. Its pixels: those of the candidate's mask (and the parts beside it that no candidate claims,
:func:`unclaimed_parts`) joined to its top face without crossing a depth edge, either no higher than
the top face or rising from it (:func:`_joined`); a mask may hold a neighbour's side shared out to the
nearest face, which is neither. A taller part of the object that no candidate's mask holds (a part too
small for a face of its own, which :func:`unclaimed_parts` gives no candidate for being higher than its
top) raises the height, not the footprint, where its points lie over the footprint and
join the top face without a depth edge (:func:`_rising_part`): a taller neighbour standing behind stands
over its own footprint. A part of the object that no pixel of the view shows (behind the object
itself or a taller one: a mug's handle on its far side, a bottle's rim behind its cap) is not covered.

An object that rises more than :data:`PART_RISE` above its top face is made of parts
(:func:`_parts_of`): its body (the points within :data:`PART_ABOVE_TOP` of the top face) as tall as
its top face, and each piece above it that no other obstacle holds a prism of its own, completed behind
what the view shows (:func:`_pieces`); a point above the top face within :data:`ADOPT_TOL` of another
obstacle is that obstacle's (a pen's side seen over the tray it stands on), whose footprint grows to hold it.

An object the segmenter gives no candidate at all (a water bottle seen from the side: a large silhouette,
a top face under the segmenter's minimum area) is an obstacle of its own where its pixels stand clearly
above the table over a compact region of fair size, outside the arm's mask and away from the task
objects (:func:`orphan_obstacles`): footprint around its depth points as above, height their highest.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from tbbf_planner._footprint import Footprint, overlap_depth
from tbbf_planner.perception.result import Obstacle

__all__ = ["ADOPT_TOL", "DEPTH_JUMP", "ORPHAN_CLEAR_HEIGHT", "ORPHAN_MIN_AREA_PX", "ORPHAN_MIN_CORE_PX",
           "ORPHAN_MIN_HEIGHT", "PART_ABOVE_TOP", "PART_RISE", "TOP_EXPLAINS", "covering_obstacle",
           "covering_obstacles", "merge_overlapping", "moved_obstacle", "obstacle_corners", "orphan_obstacles",
           "unclaimed_parts"]

log = logging.getLogger(__name__)

_DISC_SAMPLES = 24


def obstacle_corners(fp: dict) -> np.ndarray:
    """``(k, 2)`` m: the fitted footprint's outline on the table (a box's corners counter-clockwise, or a
    disc's rim sampled at :data:`_DISC_SAMPLES` points)."""
    x, y = float(fp["x"]), float(fp["y"])
    if fp.get("kind") == "cylinder":
        a = np.linspace(0.0, 2.0 * math.pi, _DISC_SAMPLES, endpoint=False)
        r = float(fp["radius"])
        return np.c_[x + r * np.cos(a), y + r * np.sin(a)]
    c, s = math.cos(float(fp["yaw"])), math.sin(float(fp["yaw"]))
    hl, hw = float(fp["length"]) / 2.0, float(fp["width"]) / 2.0
    local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


#: m: mask points lower than this above the table are not the object's (a colour foreground's flat rim)
_HULL_MIN_HEIGHT = 0.003
#: m: a pixel higher than this above the table is an object's (the classical backend's foreground height)
ORPHAN_MIN_HEIGHT = 0.006
#: m: how far an unclaimed part may rise above the top face of the candidate it joins (depth noise)
PART_ABOVE_TOP = 0.005
#: m: an object whose seen points all lie within this of its top face's fit is a prism under that face,
#: and keeps the fit: about 3 standard deviations of the sensor's depth noise across the table
#: (:data:`~tbbf_planner.data.depth_sensor.SIGMA_1M` x z^2 at z of 1.1-1.2 m), which a hull of the raw
#: points would add to the object's outline
TOP_EXPLAINS = 0.005
#: m: a depth jump between neighbouring pixels larger than this is an occlusion edge between two objects
DEPTH_JUMP = 0.012
#: m: an obstacle whose seen points rise more than this above its top face is made of parts
#: (:func:`_parts`): its body under the top face and each part above it, each a prism of its own
PART_RISE = 0.015
#: px: an object no candidate holds is an obstacle from this many pixels (the segmenter's ``min_area_px``)
ORPHAN_MIN_AREA_PX = 120
#: px: ... of which this many survive a 5x5 erosion (a compact region, not a sliver along an edge)
ORPHAN_MIN_CORE_PX = 30
#: m: ... and whose 90th-percentile height is at least this (twice the foreground's height, about 4 sigma
#: of the depth noise at the far end of the table)
ORPHAN_CLEAR_HEIGHT = 0.012


def _box_fp(cx: float, cy: float, w: float, h: float, deg: float, extra: dict | None = None) -> dict:
    """A box footprint dict from ``cv2.minAreaRect``'s ``(centre, (w, h), angle)`` (m, deg): length the
    longer side, yaw along it, wrapped into (-pi, pi]."""
    length, width, yaw = (w, h, math.radians(deg)) if w >= h else (h, w, math.radians(deg) + math.pi / 2)
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    return {"x": float(cx), "y": float(cy), "yaw": yaw, "kind": "box", "length": float(length),
            "width": float(width), "radius": 0.0, "area": float(length * width),
            "elongation": float(length / max(width, 1e-9)), **(extra or {})}


def covering_obstacle(seg, cand, extra: np.ndarray | None = None, split: bool = False):
    """The :class:`Obstacle` of candidate ``cand`` of the segmentation ``seg`` that covers what the view
    shows of it (module docstring): footprint around the depth points of its mask that are its own (and
    of ``extra``, a bool image of pixels that are the same object's), height the highest filtered height
    there, at least its top face's. Its own: joined to its top face without crossing a depth edge, either
    no higher than the top face or rising from it (:func:`_joined`); the height also counts a taller part
    that no candidate holds, over the footprint (:func:`_rising_part`). A view without depth (or a mask
    without depth points) gives the top face's fit and height as they are. With ``split``:
    ``(obstacle, body, pad)``, ``body`` as :func:`_body` gives it (None where nothing rises above the
    top face), ``pad`` the half pixel's spacing the footprints were grown by."""
    import cv2

    fp = cand.footprint.to_dict()
    view = seg.view
    if view.depth is None:
        ob = Obstacle(cand.index, fp, float(cand.height))
        return (ob, None, 0.0) if split else ob
    mask = cand.mask if extra is None else cand.mask | extra
    height = np.where(mask & np.isfinite(seg.height), seg.height, -1.0).astype(np.float32)
    h0, seen = float(cand.height), mask & np.isfinite(view.depth)
    below = seen & (height > _HULL_MIN_HEIGHT) & (height <= h0 + PART_ABOVE_TOP)
    above = seen & (height >= h0 - PART_ABOVE_TOP)  # a taller part rises from the top face, never from below it
    own = _joined(view.depth, below, cand.top_mask) | _joined(view.depth, above, cand.top_mask)
    vs, us = np.nonzero(own)
    if len(us) < 3:
        ob = Obstacle(cand.index, fp, float(cand.height))
        return (ob, None, 0.0) if split else ob
    z = view.depth[vs, us].astype(np.float64)
    p = view.rays_W(np.stack([us, vs], axis=1).astype(np.float64)) * z[:, None] + view.X_WC[:3, 3]
    xy = p[:, :2]
    pad = 0.5 * float(z.max()) / min(view.camera.fx, view.camera.fy)  # the points are pixel centres
    out = _hull_fp(xy, pad)
    beyond = float(_outside(xy, fp).max())
    fit = fp if beyond <= TOP_EXPLAINS else out  # a prism under its top face: the face's fit, not grown by noise
    rising = _rising_part(seg, cand, above, fit, pad)
    if rising is not None:  # a taller part no candidate holds, over the footprint: the height, not the footprint
        height = np.where(rising[0], rising[1], height).astype(np.float32)
    tall = own if rising is None else own | rising[0]
    hf = cv2.medianBlur(np.where(tall, height, -1.0).astype(np.float32), 5)
    h = max(float(cand.height), float(hf[tall].max()))
    ob = Obstacle(cand.index, {**fit, "top_height": float(cand.height), "beyond_top": beyond}, h)
    return (ob, _body(seg, cand, tall, hf, fp, pad, h), pad) if split else ob


def _hull_fp(xy: np.ndarray, pad: float) -> dict:
    """The footprint dict around the points ``xy (n, 2)`` m, grown by ``pad``: the smaller in area of their
    minimum-area rectangle and their smallest circle."""
    import cv2

    c0 = xy.mean(axis=0)
    pts = ((xy - c0) * 1000.0).astype(np.float32)  # mm: float32 keeps precision
    (rx, ry), (w, h), deg = cv2.minAreaRect(pts)
    (ex, ey), r = cv2.minEnclosingCircle(pts)
    w, h, r = w / 1000.0 + 2 * pad, h / 1000.0 + 2 * pad, r / 1000.0 + pad
    if math.pi * r * r < w * h:
        x, y = c0 + np.array([ex, ey]) / 1000.0
        return {"x": float(x), "y": float(y), "yaw": 0.0, "kind": "cylinder", "length": 2 * r, "width": 2 * r,
                "radius": r, "area": math.pi * r * r, "elongation": 1.0}
    x, y = c0 + np.array([rx, ry]) / 1000.0
    return _box_fp(x, y, w, h, deg)


def _points_xy(view, vs: np.ndarray, us: np.ndarray) -> np.ndarray:
    """``(n, 2)`` m: where on the table the pixels ``(vs, us)`` of the view's depth lie (their points' x, y)."""
    z = view.depth[vs, us].astype(np.float64)
    p = view.rays_W(np.stack([us, vs], axis=1).astype(np.float64)) * z[:, None] + view.X_WC[:3, 3]
    return p[:, :2]


def _body(seg, cand, tall: np.ndarray, hf: np.ndarray, fp: dict, pad: float, h: float):
    """``(body, rising)`` of an obstacle whose seen points rise more than :data:`PART_RISE` above its top
    face, or None: ``body``, the prism ``(footprint, height)`` around the pixels of ``tall`` whose filtered
    height ``hf`` is within :data:`PART_ABOVE_TOP` of the top face (the top face's fit ``fp`` where they
    all lie within :data:`TOP_EXPLAINS` of it); ``rising (n, 3)``, the points above it (x, y and the
    filtered height)."""
    h0 = float(cand.height)
    if h - h0 <= PART_RISE:
        return None
    view = seg.view
    rise = tall & (hf > h0 + PART_ABOVE_TOP)
    body = tall & ~rise
    if not body.any() or not rise.any():
        return None
    vs, us = np.nonzero(body)
    xy = _points_xy(view, vs, us)
    body_fp = fp if float(_outside(xy, fp).max()) <= TOP_EXPLAINS else _hull_fp(xy, pad)
    vs, us = np.nonzero(rise)
    return (body_fp, max(h0, float(hf[body].max()))), np.c_[_points_xy(view, vs, us), hf[vs, us]], (vs, us), hf


def _contained(a: tuple[dict, float], b: tuple[dict, float]) -> bool:
    """Whether the prism ``a`` (footprint, height) lies inside the prism ``b``."""
    return a[1] <= b[1] + 1e-6 and float(_outside(obstacle_corners(a[0]), b[0]).max()) <= 1e-6


def _pruned(prisms: list[tuple[dict, float]]) -> list[tuple[dict, float]]:
    """``prisms`` less those inside another (the larger kept first)."""
    kept: list[tuple[dict, float]] = []
    for p in sorted(prisms, key=lambda p: -float(p[0].get("area", 0.0)) * p[1]):
        if not any(_contained(p, q) for q in kept):
            kept.append(p)
    return kept


def _rising_part(seg, cand, above: np.ndarray, fit: dict, pad: float):
    """``(pixels, heights)`` of the part of ``cand``'s object higher than its top face that no candidate's
    mask holds (module docstring), or None: pixels no candidate claims that stand more than
    :data:`PART_ABOVE_TOP` above the top face by their MEASURED depth (the arm's margin in ``seg.height``
    is raised to the arm's height), joined to the top face through ``above`` without crossing a depth edge,
    whose points lie over the footprint ``fit`` (within ``pad``). A taller neighbour behind the object
    stands over its own footprint, not over this one; an arm reaching over the object is a depth edge away."""
    view = seg.view
    claimed = np.zeros(cand.mask.shape, bool)
    for c in seg.candidates:
        claimed |= c.mask
    h_min = float(cand.height) + PART_ABOVE_TOP  # (``seg.height`` is never below the measured height)
    loose = ~claimed & np.isfinite(view.depth) & (np.nan_to_num(seg.height, nan=-1.0) > h_min)
    if not loose.any():
        return None
    vs, us = np.nonzero(_joined(view.depth, above | loose, cand.top_mask) & loose)
    if len(us) == 0:
        return None
    z = view.depth[vs, us].astype(np.float64)
    p = view.rays_W(np.stack([us, vs], axis=1).astype(np.float64)) * z[:, None] + view.X_WC[:3, 3]
    raw = seg.plane.height(p)
    sel = raw > h_min
    sel[sel] = _outside(p[sel, :2], fit) <= pad
    if not sel.any():
        return None
    over, heights = np.zeros(cand.mask.shape, bool), np.zeros(cand.mask.shape, np.float32)
    over[vs[sel], us[sel]] = True
    heights[vs[sel], us[sel]] = raw[sel]
    log.info("obstacle %d: %d pixels of a taller part over its footprint, up to %.3f m", cand.index,
             int(sel.sum()), float(raw[sel].max()))
    return over, heights


def _outside(xy: np.ndarray, fp: dict) -> np.ndarray:
    """m, how far each point of ``xy`` (n, 2) lies outside the footprint ``fp`` (0 inside)."""
    d = xy - [float(fp["x"]), float(fp["y"])]
    if fp.get("kind") == "cylinder":
        return np.maximum(np.hypot(d[:, 0], d[:, 1]) - float(fp["radius"]), 0.0)
    c, s = math.cos(float(fp["yaw"])), math.sin(float(fp["yaw"]))
    u = np.abs(d @ [c, s]) - float(fp["length"]) / 2
    v = np.abs(d @ [-s, c]) - float(fp["width"]) / 2
    return np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))


def _joined(depth: np.ndarray, mask: np.ndarray, top: np.ndarray) -> np.ndarray:
    """The pixels of ``mask`` joined to the top face ``top`` without crossing a depth edge (a jump of more
    than :data:`DEPTH_JUMP` between neighbouring pixels: where a nearer object hides a farther one); an
    edge pixel at the depth of a joined neighbour is joined too."""
    import cv2

    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return mask
    y0, y1, x0, x1 = max(rows[0] - 1, 0), rows[-1] + 2, max(cols[0] - 1, 0), cols[-1] + 2
    z = depth[y0:y1, x0:x1].astype(np.float64)
    edge = np.zeros(z.shape, bool)
    with np.errstate(invalid="ignore"):
        jx, jy = np.abs(np.diff(z, axis=1)) > DEPTH_JUMP, np.abs(np.diff(z, axis=0)) > DEPTH_JUMP
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:, :] |= jy
    edge[:-1, :] |= jy
    m = mask[y0:y1, x0:x1]
    inner = m & ~edge
    n, lab = cv2.connectedComponents(inner.astype(np.uint8), connectivity=8)
    keep = np.unique(lab[inner & top[y0:y1, x0:x1]])
    kept = np.isin(lab, keep[keep > 0])
    k3 = np.ones((3, 3), np.uint8)  # an edge pixel next to a kept one at its depth is on the kept side
    near_lo = cv2.erode(np.where(kept, z, 1e3).astype(np.float32), k3) - DEPTH_JUMP
    near_hi = cv2.dilate(np.where(kept, z, -1e3).astype(np.float32), k3) + DEPTH_JUMP
    with np.errstate(invalid="ignore"):
        kept |= m & edge & (z >= near_lo) & (z <= near_hi)
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = kept
    return out


def unclaimed_parts(seg, min_height: float = ORPHAN_MIN_HEIGHT) -> tuple[np.ndarray, list[set[int]]]:
    """The pixels that stand more than ``min_height`` above the table but belong to no candidate of
    ``seg`` (a part too thin or too small for a top face of its own: a photo frame's base in front of
    its panel), as ``(labels, touches)``: their connected components (``labels``, int (H, W), 0 none;
    opened 3x3 first, so single noisy pixels go) and per component ``k`` (``touches[k - 1]``) the
    indices of the candidates it touches (within 2 pixels) and could be part of: no part of an object
    stands higher than its top face, so a component higher than a candidate's top by more than
    :data:`PART_ABOVE_TOP` (the arm reaching into the view behind an object) is not that candidate's."""
    import cv2

    claimed = np.zeros(seg.height.shape, bool)
    for c in seg.candidates:
        claimed |= c.mask
    loose = (np.nan_to_num(seg.height, nan=0.0) > min_height) & ~claimed
    loose = cv2.morphologyEx(loose.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels = cv2.connectedComponents(loose, connectivity=8)
    touches: list[set[int]] = [set() for _ in range(n - 1)]
    if n > 1:
        h = np.nan_to_num(seg.height, nan=-1.0).astype(np.float32)
        tops = np.full(n, -np.inf)
        np.maximum.at(tops, labels.ravel(), h.ravel())
        tops = tops[1:]
        kernel = np.ones((5, 5), np.uint8)
        for c in seg.candidates:
            near = cv2.dilate(c.mask.astype(np.uint8), kernel) > 0
            for k in np.unique(labels[near]):
                if k and tops[k - 1] <= c.height + PART_ABOVE_TOP:
                    touches[k - 1].add(c.index)
    return labels, touches


def covering_obstacles(seg, used) -> list[Obstacle]:
    """The :func:`covering_obstacle` of every candidate of ``seg`` whose index is not in ``used`` (the
    task objects' candidates), in candidate order; each also covers the unclaimed parts
    (:func:`unclaimed_parts`) that touch it and no task object's candidate. Then the objects no candidate
    holds (:func:`orphan_obstacles`), numbered after the candidates."""
    labels, touches = unclaimed_parts(seg) if seg.view.depth is not None else (None, [])
    out = []
    for c in seg.candidates:
        if c.index in used:
            continue
        ks = [k + 1 for k, t in enumerate(touches) if c.index in t and not (t & set(used))]
        extra = np.isin(labels, ks) if ks else None
        if ks:
            log.info("obstacle %d: %d unclaimed pixels beside it are its own", c.index, int(extra.sum()))
        out.append(covering_obstacle(seg, c, extra, split=True))
    out = _parts_of(seg, out)
    if labels is not None:
        out += orphan_obstacles(seg, used, labels, touches)
    return out


def orphan_obstacles(seg, used, labels: np.ndarray, touches: list[set[int]]) -> list[Obstacle]:
    """The obstacles of the objects that stand clearly above the table but that no candidate holds (a
    water bottle seen from the side, whose small top face is under the segmenter's minimum): each
    connected region of the unclaimed parts (``labels``, ``touches``: :func:`unclaimed_parts`) that no
    candidate takes as its own, less the robot self-filter's reach around the arm (``robot_reach``: what
    is not clearly in front of the arm within
    :data:`~tbbf_planner.perception.self_filter.DEPTH_REACH_PX` of it), with no pixel within 2 of a task
    object's candidate, that holds at least :data:`ORPHAN_MIN_AREA_PX` pixels, a compact core (at least
    :data:`ORPHAN_MIN_CORE_PX` survive a 5x5 erosion: no sliver along an edge) and a 90th-percentile
    height of :data:`ORPHAN_CLEAR_HEIGHT` or more. Footprint :func:`_hull_fit` around its depth points,
    height the highest 5x5-median-filtered height there. Their candidate numbers follow the candidates'
    (they name the obstacles)."""
    import cv2

    from tbbf_planner.perception.self_filter import robot_mask_of

    if not touches:
        return []
    view = seg.view
    taken = np.array([bool(t) for t in touches])  # attached to a candidate (or touching a task object's)
    loose = (labels > 0) & ~np.concatenate([[True], taken])[labels]
    arm = getattr(view, "robot_reach", None)
    arm = robot_mask_of(view) if arm is None else arm
    if arm is not None:
        loose &= ~arm
    task = np.zeros(labels.shape, bool)
    for c in seg.candidates:
        if c.index in used:
            task |= c.mask
    task = cv2.dilate(task.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    loose &= np.isfinite(view.depth)
    n, lab = cv2.connectedComponents(loose.astype(np.uint8), connectivity=8)
    if n <= 1:
        return []
    height = np.nan_to_num(seg.height, nan=-1.0).astype(np.float32)
    counts = np.bincount(lab.ravel(), minlength=n)
    core = cv2.erode(loose.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    cores = np.bincount(lab[core].ravel(), minlength=n)
    near_task = np.zeros(n, bool)
    near_task[np.unique(lab[task])] = True
    first = max((c.index for c in seg.candidates), default=-1) + 1
    out = []
    for k in range(1, n):
        if counts[k] < ORPHAN_MIN_AREA_PX or cores[k] < ORPHAN_MIN_CORE_PX or near_task[k]:
            continue
        px = lab == k
        if float(np.percentile(height[px], 90)) < ORPHAN_CLEAR_HEIGHT:
            continue
        fit, _, _ = _hull_fit(view, px)
        top = cv2.medianBlur(np.where(px, height, -1.0).astype(np.float32), 5)[px]
        h = float(top.max()) if top.max() > 0 else float(np.percentile(height[px], 90))
        ob = Obstacle(first + len(out), {**fit, "orphan_px": int(counts[k])}, h)
        log.info("obstacle %d: %d pixels up to %.3f m that no candidate holds", ob.candidate, int(counts[k]), h)
        out.append(ob)
    return out


def _hull_fit(view, pixels: np.ndarray) -> tuple[dict, np.ndarray, float]:
    """``(footprint, xy, pad)``: :func:`_hull_fp` around the table-plane points ``xy`` (n, 2) of the depth
    of ``pixels`` (at least 3 with depth), grown by ``pad``, half a pixel's spacing at the farthest point
    (the points are pixel centres)."""
    vs, us = np.nonzero(pixels & np.isfinite(view.depth))
    pad = 0.5 * float(view.depth[vs, us].max()) / min(view.camera.fx, view.camera.fy)
    xy = _points_xy(view, vs, us)
    return _hull_fp(xy, pad), xy, pad


#: m: how far outside another obstacle's footprint a point rising above an obstacle's top face may lie and
#: still be that other obstacle's (:func:`_parts_of`): depth noise and mixed pixels at its rim
ADOPT_TOL = 0.005


def _parts_of(seg, cover: list) -> list[Obstacle]:
    """The obstacles of ``cover`` (``(obstacle, body, pad)`` each, :func:`covering_obstacle` with
    ``split``), those that rise more than :data:`PART_RISE` above their top face made of parts (module
    docstring): the body under the top face and, of the points above it, those that lie in no other
    obstacle's prism each connected piece a part of its own (:func:`_pieces`). A point above the top face
    within :data:`ADOPT_TOL` of another obstacle's prism (and no higher than it by more than
    :data:`PART_ABOVE_TOP`) is that obstacle's, whose footprint then grows to hold it and by
    :data:`ADOPT_TOL` more (it stands over the body: its rim is a depth edge, whose pixels the sensor drops
    or mixes): the sides of a pen
    holder's pens, seen over its tray and so in the tray's mask, are the pens' own obstacles where the pens
    have candidates, and a part of the tray's obstacle where they have none. Merged
    (:func:`merge_overlapping`), the tray and its pens are one obstacle of parts."""
    obs = [c[0] for c in cover]
    adopted: dict[int, list[np.ndarray]] = {}
    parts: dict[int, tuple] = {}
    for i, (ob, body, pad) in enumerate(cover):
        if body is None:
            continue
        (fp, h), pts, (vs, us), hf = body
        owner = np.full(len(pts), -1)
        best = np.full(len(pts), np.inf)
        for j, other in enumerate(obs):
            if j == i:
                continue
            d = _outside(pts[:, :2], other.footprint)
            ok = (d <= ADOPT_TOL + pad) & (pts[:, 2] <= other.height + PART_ABOVE_TOP) & (d < best)
            owner[ok], best[ok] = j, d[ok]
        for j in np.unique(owner[owner >= 0]):
            adopted.setdefault(int(j), []).append(pts[owner == j, :2])
        loose = owner < 0
        pieces = _pieces(seg.view, vs[loose], us[loose], hf, pad) if loose.any() else []
        info = {"top_height": ob.footprint.get("top_height", h), "beyond_top": ob.footprint.get("beyond_top", 0.0)}
        if not pieces:
            log.info("obstacle %d: the %d points above its top face are other obstacles': %.3f m tall, not %.3f m",
                     ob.candidate, len(pts), h, ob.height)
            obs[i] = Obstacle(ob.candidate, {**fp, **info, "lowered_from": ob.height}, h)
            continue
        log.info("obstacle %d: its body %.3f m tall and %d part(s) above it up to %.3f m", ob.candidate, h,
                 len(pieces), max(v for _, v in pieces))
        parts[i] = ((fp, h), *pieces)
    for j, xys in adopted.items():
        # it stands over the other's body, so its rim is a depth edge over a lower surface, whose pixels the
        # sensor drops or mixes: grown by ADOPT_TOL around what it holds
        ob = obs[j]
        grown = _hull_fp(np.vstack([obstacle_corners(ob.footprint), *xys]), ADOPT_TOL)
        obs[j] = Obstacle(ob.candidate, {**grown, "top_height": ob.footprint.get("top_height", ob.height),
                                         "beyond_top": ob.footprint.get("beyond_top", 0.0)}, ob.height, ob.parts)
    for i, ps in parts.items():
        kept = _pruned(list(ps))
        obs[i] = Obstacle(obs[i].candidate, obs[i].footprint, obs[i].height,
                          tuple({"footprint": f, "height": v} for f, v in kept) if len(kept) > 1 else ())
    return obs


def _pieces(view, vs: np.ndarray, us: np.ndarray, hf: np.ndarray, pad: float) -> list[tuple[dict, float]]:
    """The prisms ``(footprint, height)`` of the pixels ``(vs, us)`` of an obstacle that rise above its
    body, one per piece connected in the image without crossing a depth edge (a pen in front of another
    is two pieces; an edge pixel joins the piece next to it): around its points and the same points moved
    away from the camera by the piece's width across the view (the far side of a pen or a cap, which the view
    cannot show, lies behind what it shows: a round part is as deep as it is wide), as tall as its highest
    filtered height ``hf``."""
    import cv2

    mask = np.zeros(hf.shape, bool)
    mask[vs, us] = True
    z = np.nan_to_num(view.depth.astype(np.float64), nan=0.0)
    edge = np.zeros(mask.shape, bool)
    jx, jy = np.abs(np.diff(z, axis=1)) > DEPTH_JUMP, np.abs(np.diff(z, axis=0)) > DEPTH_JUMP
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:, :] |= jy
    edge[:-1, :] |= jy
    n, lab = cv2.connectedComponents((mask & ~edge).astype(np.uint8), connectivity=8)
    grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8)).astype(int)
    left = mask & (lab == 0)
    lab[left] = grown[left]
    still = mask & (lab == 0)
    if still.any():  # edge pixels next to no piece: pieces of their own
        m, lab2 = cv2.connectedComponents(still.astype(np.uint8), connectivity=8)
        lab[still] = lab2[still] + n - 1
        n += m - 1
    cam = np.asarray(view.X_WC[:3, 3][:2], float)
    out = []
    for k in range(1, n):
        pv, pu = np.nonzero(lab == k)
        if pv.size == 0:
            continue
        xy = _points_xy(view, pv, pu)
        d = xy.mean(axis=0) - cam
        d = d / max(float(np.linalg.norm(d)), 1e-9)
        across = float(np.ptp(xy @ np.array([-d[1], d[0]]))) + 2 * pad
        out.append((_hull_fp(np.vstack([xy, xy + across * d]), pad), float(hf[pv, pu].max())))
    return out


def moved_obstacle(ob: Obstacle, move) -> Obstacle:
    """``ob`` with its footprint's centre, and each part's, at ``move(x, y) -> (x, y)``."""
    def moved(fp: dict) -> dict:
        x, y = move(fp["x"], fp["y"])
        return {**fp, "x": x, "y": y}

    return Obstacle(ob.candidate, moved(ob.footprint), ob.height,
                    tuple({**p, "footprint": moved(p["footprint"])} for p in ob.parts))


def _footprint(ob: Obstacle) -> Footprint:
    fp = ob.footprint
    z = (0.0, float(ob.height) if np.isfinite(ob.height) else math.inf)
    if fp.get("kind") == "cylinder":
        return Footprint(np.array([fp["x"], fp["y"]], float), float(fp["radius"]), None, z)
    v = obstacle_corners(fp)
    return Footprint(v.mean(axis=0), 0.0, v, z)


def _merged(a: Obstacle, b: Obstacle) -> Obstacle:
    """One box around ``a`` and ``b``: the minimum-area rectangle of their outlines, the taller height."""
    import cv2

    pts = np.vstack([obstacle_corners(a.footprint), obstacle_corners(b.footprint)]).astype(np.float32)
    (cx, cy), (w, h), deg = cv2.minAreaRect(pts)
    heights = [v for v in (a.height, b.height) if np.isfinite(v)]
    fp = _box_fp(cx, cy, w, h, deg, {"merged_from": sorted({*a.footprint.get("merged_from", [a.candidate]),
                                                            *b.footprint.get("merged_from", [b.candidate])})})
    prisms = _pruned(a.prisms() + b.prisms()) if all(np.isfinite(v) for v in (a.height, b.height)) else []
    parts = tuple({"footprint": f, "height": v} for f, v in prisms) if len(prisms) > 1 else ()
    return Obstacle(min(a.candidate, b.candidate), fp, max(heights) if heights else math.nan, parts)


def merge_overlapping(obstacles: Sequence[Obstacle], tolerance: float) -> list[Obstacle]:
    """``obstacles`` with every pair whose footprints overlap by more than ``tolerance`` (m) merged
    (module docstring); order kept by first candidate. The input is not changed."""
    out = list(obstacles)
    changed = True
    while changed:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                d = overlap_depth(_footprint(out[i]), _footprint(out[j]))
                if d > tolerance:
                    log.info("perceived obstacles %d and %d overlap by %.1f mm: merged", out[i].candidate,
                             out[j].candidate, d * 1e3)
                    out[i] = _merged(out[i], out[j])
                    del out[j]
                    changed = True
                    break
            if changed:
                break
    return out
