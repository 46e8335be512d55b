"""ActionREG: register the task objects of a demonstration in the image of a new scene.

:func:`register_views` runs the paper's Algorithm 2 on two calibrated RGB-D views:

1. both views are segmented by the same :class:`~tbbf_planner.perception.segment.MaskBackend` (default
   the classical backend);
2. each keyframe prompt (:mod:`tbbf_planner.perception.prompts`) selects the demonstration candidate whose
   top face lies under the hand (the nearest in x, y of W, within ``prompt_radius``); the prompts of one
   object (the same label, or the same candidate when unlabelled) vote;
3. the new view's candidates are filtered by the object's top-face area and height (ComputeArea);
4. identity: SIFT on top-down warps of the demonstration's top face and each remaining candidate's
   (:mod:`tbbf_planner.perception.match`); the candidate with the most RANSAC inliers is the object. A
   second candidate about as good (``RegisterConfig.ambiguity_ratio`` / ``inlier_margin``) makes the match
   ambiguous: both are reported and no pose is given for planning. Objects with too few features for any candidate
   (textureless) are identified by shape (area, height, sides) with the same ambiguity rule;
5. pose: position is the centroid of the candidate's top face on the plane at its height (back-projected
   pixels, each weighted by the area it covers); a box's yaw is the direction of its footprint's major axis
   (:func:`~tbbf_planner.perception.planar.fit_footprint`), taken on the side of the half-turn that the
   SIFT rotation predicts — or the SIFT yaw (the demonstration's yaw plus the rotation) when the two
   disagree by more than 5 degrees and at least 10 inliers support it; a cylinder's yaw
   is the SIFT rotation (meaningless without texture: symmetry 0). The SIFT prediction and the footprint
   estimate are both reported (``match.cross_check_*``).

Every object of the new view not matched is an obstacle (footprint and height). Nothing here reads a
scene's objects: the inputs are images, depth, the camera and the prompts.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.match import Features, Match, features, match_views, topdown
from tbbf_planner.perception.planar import View, ray_points, wrap_angle
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.result import (ObjectRegistration, ObjectStatus, Obstacle, PerceivedPose, Registration,
                                            RegistrationStatus)
from tbbf_planner.perception.segment import Candidate, ClassicalBackend, MaskBackend, Segmentation

logger = logging.getLogger(__name__)

__all__ = ["RegisterConfig", "register_views"]


@dataclass(frozen=True)
class RegisterConfig:
    """Thresholds of the registration (lengths in m).

    Attributes:
        prompt_radius: a prompt selects a candidate whose top face comes this close to the hand's x, y.
        area_range: a new candidate's top-face area over the demonstration's must lie in this range (wide
            below 1: clutter can hide part of an object).
        height_tol, height_rel: ... and its height by max(height_tol, height_rel * height).
        min_inliers: fewer SIFT inliers than this for every candidate: identity by shape and colour.
        ambiguity_ratio, inlier_margin: a runner-up with at least 3 inliers and this fraction of the best's
            inliers, or fewer than ``inlier_margin`` less, is ambiguous (at a few inliers the counts
            differ by chance: a wrong texture gets 0-2).
        shape_margin: textureless: a runner-up whose shape distance is within this of the best's is
            ambiguous (shape distance: relative differences of area, sides and height, summed, plus the
            top faces' chroma difference over 25 Lab units).
        shape_gate: with SIFT, a runner-up whose shape distance exceeds the best's by more than this is
            no contender however many inliers it has.
        seed: seeds the RANSAC.
    """

    prompt_radius: float = 0.05
    area_range: tuple[float, float] = (0.45, 1.6)
    height_tol: float = 0.012
    height_rel: float = 0.2
    min_inliers: int = 5
    ambiguity_ratio: float = 0.8
    inlier_margin: int = 5
    shape_margin: float = 0.08
    shape_gate: float = 0.5
    seed: int = 0


def _top_xy(view: View, seg: Segmentation, c: Candidate, step: int = 2) -> np.ndarray:
    vs, us = np.nonzero(c.top_mask[::step, ::step])
    uv = np.stack([us * step, vs * step], axis=1).astype(np.float64)
    p = ray_points(view, seg.plane, uv, c.height)
    return p[np.isfinite(p).all(axis=1), :2]


def _select(prompts: list[Prompt], seg: Segmentation, cfg: RegisterConfig) -> list[int | None]:
    """The demonstration candidate each prompt selects (None: nothing within ``prompt_radius``)."""
    tops = [_top_xy(seg.view, seg, c) for c in seg.candidates]
    out: list[int | None] = []
    for p in prompts:
        best, best_d = None, cfg.prompt_radius
        for c, xy in zip(seg.candidates, tops):
            if len(xy) == 0:
                continue
            d = float(np.min(np.hypot(xy[:, 0] - p.p_WE[0], xy[:, 1] - p.p_WE[1])))
            # inside the face: prefer the highest face under the hand (an object on a surface)
            if d < best_d - 1e-4 or (best is not None and d <= 0.004 and best_d <= 0.004
                                      and c.height > seg.candidates[best].height):
                best, best_d = c.index, d
        out.append(best)
    return out


def _group(prompts: list[Prompt], chosen: list[int | None]) -> dict[str, tuple[list[Prompt], int | None]]:
    """object name -> (its prompts, the candidate they vote for)."""
    groups: dict[str, list[tuple[Prompt, int | None]]] = {}
    for p, c in zip(prompts, chosen):
        key = p.obj if p.obj else (f"object_{c}" if c is not None else f"object_unresolved_{p.segment}")
        groups.setdefault(key, []).append((p, c))
    out = {}
    for name, items in groups.items():
        votes = [c for _, c in items if c is not None]
        cand = max(set(votes), key=votes.count) if votes else None
        out[name] = ([p for p, _ in items], cand)
    return out


def _shape_distance(a: Candidate, b: Candidate) -> float:
    """Relative differences of top-face area, sides and height, plus the chroma difference / ``_CHROMA``."""
    fa, fb = a.footprint, b.footprint
    chroma = float(np.hypot(a.color_ab[0] - b.color_ab[0], a.color_ab[1] - b.color_ab[1]))
    return (abs(fa.area - fb.area) / fa.area + abs(fa.length - fb.length) / max(fa.length, 1e-3)
            + abs(fa.width - fb.width) / max(fa.width, 1e-3) + abs(a.height - b.height) / max(a.height, 0.01)
            + chroma / _CHROMA)


#: rad: footprint and SIFT yaws further apart than this ...
_YAW_DISAGREE = math.radians(5.0)
#: ... with at least this many inliers: the SIFT yaw is taken
_YAW_TRUST_INLIERS = 10

#: Lab chroma units that count as much as a 100 % size difference in the shape distance
_CHROMA = 25.0


def _passes(d: Candidate, c: Candidate, cfg: RegisterConfig) -> bool:
    """ComputeArea: the candidate's top-face area and height are the demonstration object's."""
    ratio = c.footprint.area / max(d.footprint.area, 1e-9)
    ok_area = cfg.area_range[0] <= ratio <= cfg.area_range[1]
    ok_h = abs(c.height - d.height) <= max(cfg.height_tol, cfg.height_rel * d.height)
    return ok_area and ok_h


def _pose(c: Candidate) -> PerceivedPose:
    fp = c.footprint
    return PerceivedPose(fp.x, fp.y, fp.yaw if fp.kind == "box" else 0.0, c.height, fp.to_dict())


def _new_pose(d: Candidate, c: Candidate, m: Match | None) -> tuple[PerceivedPose, dict]:
    """The new pose of the object (module docstring, step 5) and the cross-checks."""
    demo = _pose(d)
    fp = c.footprint
    checks: dict = {}
    if m is not None:
        pred_xy = m.apply(np.array([[demo.x, demo.y]]))[0]
        checks["cross_check_position"] = float(math.hypot(pred_xy[0] - fp.x, pred_xy[1] - fp.y))
        yaw_sift = wrap_angle(demo.yaw + m.rotation)
        checks["yaw_sift"] = yaw_sift
    if d.footprint.kind == "box":
        yaw_fp = fp.yaw
        yaw = wrap_angle(yaw_fp)
        if m is not None:  # the half-turn the SIFT rotation says
            yaw_fp = yaw_fp + math.pi * round((yaw_sift - yaw_fp) / math.pi)
            checks["cross_check_yaw"] = abs(wrap_angle(yaw_fp - yaw_sift))
            yaw = wrap_angle(yaw_fp)
            # a footprint far from a well-supported SIFT turn was cut by clutter or merged with a neighbour
            if checks["cross_check_yaw"] > _YAW_DISAGREE and m.inliers >= _YAW_TRUST_INLIERS:
                yaw = yaw_sift
        checks["yaw_footprint"] = wrap_angle(yaw_fp)
    else:
        yaw = checks.get("yaw_sift", 0.0)
    return PerceivedPose(fp.x, fp.y, yaw, c.height, fp.to_dict()), checks


def _feature_mask(c: Candidate) -> np.ndarray:
    """Where SIFT looks: the top face grown by 2 pixels (its band of heights is narrow, for the footprint's
    sake; the features near its edge still belong to it), inside the candidate."""
    import cv2

    return (cv2.dilate(c.top_mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0) & c.mask


def _identify(d: Candidate, fd: Features, seg_new: Segmentation, feats_new: dict[int, Features],
              cfg: RegisterConfig, name: str) -> tuple[list[tuple[Candidate, Match]], list[Candidate]]:
    """The candidates that pass the filter, with their matches, best first; and the filtered-out ones."""
    scored, rejected = [], []
    for c in seg_new.candidates:
        if not _passes(d, c, cfg):
            rejected.append(c)
            continue
        if c.index not in feats_new:
            td = topdown(seg_new.view, seg_new.plane, _feature_mask(c), c.height, c.footprint.corners())
            feats_new[c.index] = features(td)
        scored.append((c, match_views(fd, feats_new[c.index], seed=cfg.seed)))
    scored.sort(key=lambda cm: -cm[1].inliers)
    logger.debug("%s: candidates %s", name, [(c.index, m.inliers) for c, m in scored])
    return scored, rejected


def _decide(d: Candidate, scored: list[tuple[Candidate, Match]], cfg: RegisterConfig):
    """(method, chosen [(cand, match)], confidence, alternatives) from the scored candidates."""
    alts = [{"candidate": c.index, "inliers": m.inliers, "shape_distance": _shape_distance(d, c)} for c, m in scored]
    if scored and scored[0][1].inliers >= cfg.min_inliers:
        best = scored[0][1].inliers
        second = scored[1][1].inliers if len(scored) > 1 else 0
        s_best = _shape_distance(d, scored[0][0])
        # a runner-up is a contender only if its shape and colour are about as close as the best's: a few
        # chance inliers on a similar texture of another shape do not make a match ambiguous
        tied = [cm for cm in scored if cm[1].inliers >= 3 and (cm[1].inliers >= cfg.ambiguity_ratio * best
                                                                 or best - cm[1].inliers < cfg.inlier_margin)
                and _shape_distance(d, cm[0]) <= s_best + cfg.shape_gate]
        conf = (1.0 - second / best) * min(1.0, best / (3.0 * cfg.min_inliers))
        return "sift", tied, conf, alts
    by_shape = sorted(scored, key=lambda cm: _shape_distance(d, cm[0]))
    if not by_shape:
        return "shape", [], 0.0, alts
    s0 = _shape_distance(d, by_shape[0][0])
    tied = [cm for cm in by_shape if _shape_distance(d, cm[0]) <= s0 + cfg.shape_margin]
    s1 = _shape_distance(d, by_shape[1][0]) if len(by_shape) > 1 else s0 + 1.0
    conf = float(np.clip((s1 - s0) / (s1 + 1e-9), 0.0, 1.0))
    return "shape", [(c, None) for c, _ in tied], conf, alts


def _segment(backend: MaskBackend, view: View, where: str, file: str | None) -> Segmentation:
    try:
        return backend.segment(view)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file if exc.file is None else exc.file,
                              field=f"{where}.{exc.field}" if exc.field else where, expected=exc.expected) from None


def register_views(demo_view: View, new_view: View, prompts: list[Prompt], *, backend: MaskBackend | None = None,
                   config: RegisterConfig | None = None,
                   files: tuple[str | None, str | None] = (None, None)) -> Registration:
    """Register the prompted objects of ``demo_view`` in ``new_view`` (module docstring).

    Raises:
        ValidationError: an image perception cannot use (wrong size, blank, no depth, no table plane); its
            field starts with ``demo.`` or ``new_image.`` and its file is from ``files`` (demo, new).
    """
    t0 = time.perf_counter()
    backend = backend or ClassicalBackend()
    cfg = config or RegisterConfig()
    seg_d = _segment(backend, demo_view, "demo", files[0])
    seg_n = _segment(backend, new_view, "new_image", files[1])
    groups = _group(prompts, _select(prompts, seg_d, cfg))
    objects, used, notes = {}, set(), []
    feats_new: dict[int, Features] = {}
    pending = []
    for name, (ps, ci) in groups.items():
        pd = [p.to_dict() for p in ps]
        if ci is None:
            objects[name] = ObjectRegistration(name, pd, ObjectStatus.NOT_IN_DEMO)
            notes.append(f"{name}: no object under the hand at frames {[p.frame for p in ps]} of the demonstration")
            continue
        d = seg_d.candidates[ci]
        fd = features(topdown(seg_d.view, seg_d.plane, _feature_mask(d), d.height, d.footprint.corners()))
        pending.append((name, pd, ci, d, fd, _identify(d, fd, seg_n, feats_new, cfg, name)[0]))
    # the best-supported objects choose first; a candidate one object took is no other's
    pending.sort(key=lambda it: -(it[5][0][1].inliers if it[5] else 0))
    for name, pd, ci, d, fd, scored in pending:
        method, chosen, conf, alts = _decide(d, [cm for cm in scored if cm[0].index not in used], cfg)
        shape = d.footprint.kind
        sym = math.pi if shape == "box" else 0.0
        reg = ObjectRegistration(name, pd, ObjectStatus.NOT_FOUND, demo_candidate=ci, demo_pose=_pose(d),
                                 shape=shape, symmetry=sym, method=method, alternatives=alts,
                                 match={"keypoints_demo": len(fd.xy)})
        if not chosen:
            notes.append(f"{name}: no candidate of the new image has its area and height")
        else:
            c, m = chosen[0]
            pose, checks = _new_pose(d, c, m)
            reg.candidate, reg.new_pose, reg.confidence = c.index, pose, float(conf)
            reg.match = {**(m.to_dict() if m is not None else {}), **checks}
            reg.status = ObjectStatus.OK if len(chosen) == 1 else ObjectStatus.AMBIGUOUS
            used.add(c.index)
            if len(chosen) > 1:
                reg.confidence = 0.0
                for a in reg.alternatives:
                    for c2, m2 in chosen[1:]:
                        if a["candidate"] == c2.index:
                            a["pose"] = _new_pose(d, c2, m2)[0].to_dict()
                            used.add(c2.index)
                notes.append(f"{name}: ambiguous between candidates {[c.index for c, _ in chosen]}")
        objects[name] = reg
    objects = [objects[name] for name in groups]
    shared = {}
    for o in objects:
        if o.demo_candidate is not None:
            shared.setdefault(o.demo_candidate, []).append(o.name)
    notes += [f"{', '.join(names)}: the prompts of these objects select the same object of the demonstration"
              for names in shared.values() if len(names) > 1]
    obstacles = [Obstacle(c.index, c.footprint.to_dict(), c.height) for c in seg_n.candidates if c.index not in used]
    if any(o.status == ObjectStatus.AMBIGUOUS for o in objects):
        status = RegistrationStatus.AMBIGUOUS
    elif all(o.status == ObjectStatus.OK for o in objects):
        status = RegistrationStatus.OK
    else:
        status = RegistrationStatus.INCOMPLETE
    planes = {"demo": seg_d.plane.to_dict(), "new": seg_n.plane.to_dict()}
    return Registration(status, objects, obstacles, backend.name, planes, time.perf_counter() - t0, notes,
                        segmentations=(seg_d, seg_n))
