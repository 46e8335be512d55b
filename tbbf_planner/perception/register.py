"""ActionREG: register the task objects of a demonstration in the image of a new scene.

:func:`register_views` runs the paper's Algorithm 2 on two calibrated RGB-D views:

1. both views are segmented by the same :class:`~tbbf_planner.perception.segment.MaskBackend` (default
   the classical backend);
2. each keyframe prompt (:mod:`tbbf_planner.perception.prompts`) selects the demonstration candidate whose
   top face lies under the hand (the nearest in x, y of W, within ``prompt_radius``) — at a Use or Release
   done holding a tool, under the tool's ends (the Grasp's candidate carried by the hand; ends over
   different candidates: ambiguous, unless the object's other prompts decide); the prompts of one
   object (the same label, or the same candidate when unlabelled) vote, Grasps and Releases more than
   Uses, and the objects take candidates one to one by the most votes in all (:func:`_group`); an object
   the votes leave between two candidates is ambiguous;
3. the new view's candidates are filtered by the object's top-face area and height (ComputeArea); a top
   face partly hidden by a nearer object or cut by the image border
   (:mod:`~tbbf_planner.perception.occlusion`) shows only a lower bound of its area;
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
   estimate are both reported (``match.cross_check_*``). A partly hidden cylinder's position is the
   centre of the demonstration's disc fitted to the rim that is seen (``match.centre_from = "rim"``).

Every object of the new view not matched is an obstacle (footprint and height). An object not found
is noted with the taller objects of the new view that could hide it, and the pieces of a face at its
height seen along their edges (:func:`~tbbf_planner.perception.occlusion.hiding_places`). Nothing here reads a
scene's objects: the inputs are images, depth, the camera and the prompts.

Before step 2 a corrector (LAP-VC, :mod:`~tbbf_planner.perception.correct`) may move the prompts onto
the objects they belong to (a held tool's prompts stay at its ends); without depth the views take the RGB-only path
(:mod:`~tbbf_planner.perception.rgb_only`): each prompted object is taken as a prism of the height its
keyframes show, in both views.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.perception.match import Features, Match, features, match_views, topdown
from tbbf_planner.perception.obstacles import covering_obstacles, moved_obstacle
from tbbf_planner.perception.planar import View, ray_points, wrap_angle
from tbbf_planner.perception.prompts import Prompt, grasped_tools, held_tool_prompts
from tbbf_planner.perception.result import (ObjectRegistration, ObjectStatus, Obstacle, PerceivedPose, Registration,
                                            RegistrationStatus)
from tbbf_planner.perception.segment import Candidate, ClassicalBackend, MaskBackend, Segmentation
from tbbf_planner.therbligs import Therblig

logger = logging.getLogger(__name__)

__all__ = ["RegisterConfig", "register_views"]


@dataclass(frozen=True)
class RegisterConfig:
    """Thresholds of the registration (lengths in m).

    Attributes:
        prompt_radius: a prompt selects a candidate whose top face comes this close to the hand's x, y.
        area_range: a new candidate's top-face area over the demonstration's must lie in this range (wide
            below 1: clutter can hide part of an object).
        hidden_from, hidden_area_min: a top face with at least ``hidden_from`` of its outline hidden
            (:meth:`~tbbf_planner.perception.segment.Segmentation.hidden_fraction`: a nearer object or the
            image border hides the rest of it) shows only a lower bound of its area: in the new view the
            range's lower end is scaled by the share of the outline seen (not below ``hidden_area_min``);
            in the demonstration view its upper end is divided by it. A face smaller than the range's
            lower end passes only if its sides fit the demonstration face's (a part of it).
        height_tol, height_rel: ... and its height by max(height_tol, height_rel * height).
        min_inliers: fewer SIFT inliers than this for every candidate: identity by shape and colour.
        ambiguity_ratio, inlier_margin: a runner-up with at least 3 inliers and this fraction of the best's
            inliers, or fewer than ``inlier_margin`` less, is ambiguous (at a few inliers the counts
            differ by chance: a wrong texture gets 0-2).
        shape_margin: textureless: a runner-up whose shape distance is within this of the best's is
            ambiguous (shape distance: relative differences of area, sides and height, summed, plus the
            top faces' chroma difference over 25 Lab units; a partly hidden face's smaller area and sides
            count no difference).
        shape_max: textureless: a candidate further than this in shape distance is not the object (the
            only candidate left of the right height is not the object for that).
        shape_gate: with SIFT, among the candidates about as well supported as the best (the ambiguity
            rule), one whose shape distance exceeds the least of theirs by more than this is no contender
            however many inliers it has; when that leaves a best with fewer than ``min_inliers``, identity
            is by shape.
        seed: seeds the RANSAC.
        undo_shift: with a corrector, take the shared shift and turn it found between the prompts and the
            demonstration's objects as the calibration's error on the table and undo it in every perceived
            pose (demonstration and new: the same camera took both images) — when at least two objects
            support it (``Correction.shift_support``): one object's offset may be its grasp's.
    """

    prompt_radius: float = 0.05
    area_range: tuple[float, float] = (0.45, 1.6)
    hidden_from: float = 0.1
    hidden_area_min: float = 0.2
    height_tol: float = 0.012
    height_rel: float = 0.2
    min_inliers: int = 5
    ambiguity_ratio: float = 0.8
    inlier_margin: int = 5
    shape_margin: float = 0.08
    shape_gate: float = 0.5
    shape_max: float = 1.5
    seed: int = 0
    undo_shift: bool = False


def _top_xy(view: View, seg: Segmentation, c: Candidate, step: int = 2) -> np.ndarray:
    vs, us = np.nonzero(c.top_mask[::step, ::step])
    uv = np.stack([us * step, vs * step], axis=1).astype(np.float64)
    p = ray_points(view, seg.plane, uv, c.height)
    return p[np.isfinite(p).all(axis=1), :2]


_END_OVER = 0.01  #: m: a held tool's end this near a top face lies over it (:func:`_select`)


def _select(prompts: list[Prompt], seg: Segmentation, cfg: RegisterConfig,
            amb: list[list[int]] | None = None) -> list[int | None]:
    """The demonstration candidate each prompt selects (None: nothing within ``prompt_radius``); a held
    tool's, the face its ends lie over (within :data:`_END_OVER`; none: under the hand), and where they lie
    over different faces, None and those faces in ``amb`` (a list per prompt, filled when given)."""
    tops = [_top_xy(seg.view, seg, c) for c in seg.candidates]

    def pick(x: float, y: float, radius: float = cfg.prompt_radius) -> int | None:
        best, best_d = None, radius
        for c, xy in zip(seg.candidates, tops):
            if len(xy) == 0:
                continue
            d = float(np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y)))
            # inside the face: prefer the highest face under the hand (an object on a surface)
            if d < best_d - 1e-4 or (best is not None and d <= 0.004 and best_d <= 0.004
                                      and c.height > seg.candidates[best].height):
                best, best_d = c.index, d
        return best

    out: list[int | None] = []
    for p in prompts:
        under = sorted({c for c in (pick(e[0], e[1], _END_OVER) for e in p.ends) if c is not None})
        if amb is not None:
            amb.append(under if len(under) > 1 else [])
        out.append(under[0] if len(under) == 1 else None if under else pick(*p.hand_xyz[:2]))
    return out


#: votes of a Grasp or Release prompt for the candidate under the hand (a Use prompt's: 1), :func:`_group`
_HAND_VOTE = 2


def _group(prompts: list[Prompt], chosen: list[int | None], notes: list[str],
           amb: list[list[int]] | None = None) -> dict[str, tuple[list[Prompt], int | None, list[int], bool]]:
    """object name -> (its prompts, the demonstration candidate it is, the candidates tied for it, whether
    that candidate is another object's).

    Each object's prompts vote for the candidates they select, a Grasp's or a Release's with
    :data:`_HAND_VOTE` votes, a Use's with one: at a Grasp or Release the hand itself holds the object, which
    lies under the TCP; at a Use a held tool acts on its target, which lies under the tool's working end,
    off the TCP by the tool's length and tilt. Two objects are two things of the demonstration image, so
    the objects take candidates one to one, the assignment with the most votes in all
    (:func:`_assign`): a keyframe bound to the wrong object (a segmentation that split one Use in two) does
    not pull its object onto another's. An unlabelled prompt joins the labelled object on the candidate it
    selects, or names it ``object_<k>``. Where the best assignments give an object different candidates,
    they are all returned (the third item; the second is then None): the demonstration does not say which
    the object is. An object that no best assignment gives a candidate keeps its most-voted one, shared
    with another object (the fourth item True): it is not registered (:func:`_pending`; the sharing is
    reported by :func:`register_views`). Prompts outvoted are reported in ``notes``. A held tool's prompt
    with ends over different candidates (``amb``) votes for none: with no other vote, they are tied."""
    groups: dict[str, list[tuple[Prompt, int | None]]] = {}
    for p, c in zip(prompts, chosen):
        if p.obj:
            groups.setdefault(p.obj, []).append((p, c))
    votes = {name: Counter() for name in groups}
    for name, items in groups.items():
        for p, c in items:
            if c is not None:
                votes[name][c] += _HAND_VOTE if p.therblig in (Therblig.GRASP, Therblig.RELEASE) else 1
    given = _assign(votes)
    owner = {next(iter(cs)): n for n, cs in given.items() if len(cs) == 1}
    for p, c in zip(prompts, chosen):  # unlabelled: the labelled object on that candidate, else its own
        if not p.obj:
            key = owner.get(c) or (f"object_{c}" if c is not None else f"object_unresolved_{p.segment}")
            groups.setdefault(key, []).append((p, c))
            votes.setdefault(key, Counter())
            if key not in owner.values() and c is not None:
                votes[key][c] += 1
                given[key] = {c}
    open_ = {}  # object -> the candidates its held tool's ends leave open
    for i, p in enumerate(prompts):
        if amb and amb[i]:
            name = p.obj or f"object_unresolved_{p.segment}"  # the group of its own, as above
            open_.setdefault(name, set()).update(amb[i])
            notes.append(f"{name}: at frame {p.frame} the held tool's ends lie over demonstration candidates "
                         f"{amb[i]}: which one it acts on is not decided")
    out = {}
    for name, items in groups.items():
        shared = name not in given and bool(votes[name])
        options = given.get(name) or ({max(votes[name], key=lambda c: (votes[name][c], -c))} if votes[name]
                                      else open_.get(name, set()))
        tied = sorted(options)
        ci = tied[0] if len(tied) == 1 else None
        out[name] = ([p for p, _ in items], ci, tied if len(tied) > 1 else [], shared)
        others = [p.frame for p, c in items if c is not None and ci is not None and c != ci and not shared]
        if others:
            notes.append(f"{name}: its prompts at frames {others} select other objects than its other prompts "
                         f"(outvoted; {name} is demonstration candidate {ci})")
    return out


#: the most one-to-one assignments :func:`_assign` enumerates (beyond, each object its most-voted candidate)
_MAX_ASSIGNMENTS = 100_000


def _assign(votes: dict[str, Counter]) -> dict[str, set[int]]:
    """object -> the candidates it gets in the one-to-one assignments of objects to voted candidates (or to
    none) with the most votes in all; an object that gets none in every such assignment is left out."""
    import itertools

    names = [n for n in votes if votes[n]]
    options = [sorted(votes[n]) + [None] for n in names]
    if math.prod(len(o) for o in options) > _MAX_ASSIGNMENTS:
        return {n: {max(votes[n], key=votes[n].get)} for n in names}
    best, winners = -1, []
    for combo in itertools.product(*options):
        taken = [c for c in combo if c is not None]
        if len(taken) != len(set(taken)):
            continue
        total = sum(votes[n][c] for n, c in zip(names, combo) if c is not None)
        if total > best:
            best, winners = total, [combo]
        elif total == best:
            winners.append(combo)
    out: dict[str, set[int]] = {}
    for combo in winners:
        for n, c in zip(names, combo):
            if c is not None:
                out.setdefault(n, set()).add(c)
    return out


def _shape_distance(a: Candidate, b: Candidate, a_hidden: bool = False, b_hidden: bool = False) -> float:
    """Relative differences of top-face area, sides and height, plus the chroma difference / ``_CHROMA``.

    A face partly hidden (``a_hidden`` / ``b_hidden``) may look smaller than it is, never larger: where it
    is the smaller one, its area and sides count no difference."""
    fa, fb = a.footprint, b.footprint

    def rel(va: float, vb: float, scale: float) -> float:
        if (vb < va and b_hidden) or (va < vb and a_hidden):
            return 0.0
        return abs(va - vb) / scale

    chroma = float(np.hypot(a.color_ab[0] - b.color_ab[0], a.color_ab[1] - b.color_ab[1]))
    return (rel(fa.area, fb.area, fa.area) + rel(fa.length, fb.length, max(fa.length, 1e-3))
            + rel(fa.width, fb.width, max(fa.width, 1e-3)) + abs(a.height - b.height) / max(a.height, 0.01)
            + chroma / _CHROMA)


#: rad: footprint and SIFT yaws further apart than this ...
_YAW_DISAGREE = math.radians(5.0)
#: ... with at least this many inliers: the SIFT yaw is taken
_YAW_TRUST_INLIERS = 10

#: Lab chroma units that count as much as a 100 % size difference in the shape distance
_CHROMA = 25.0


#: a hidden face's visible part passes only if its sides are at most this times the whole face's
_PART_FITS = 1.15


def _area_range(hidden_d: float, hidden_c: float, cfg: RegisterConfig) -> tuple[float, float]:
    """The range of top-face area ratios (new / demonstration) ComputeArea accepts, given the hidden
    shares of the two faces' outlines (``RegisterConfig.hidden_from``)."""
    lo, hi = cfg.area_range
    if hidden_c >= cfg.hidden_from:
        lo = max(cfg.hidden_area_min, lo * (1.0 - hidden_c))
    if hidden_d >= cfg.hidden_from:
        hi = hi / max(cfg.hidden_area_min, 1.0 - hidden_d)
    return lo, hi


def _passes(d: Candidate, c: Candidate, cfg: RegisterConfig, hidden: tuple[float, float] = (0.0, 0.0)) -> bool:
    """ComputeArea: the candidate's top-face area and height are the demonstration object's (``hidden``:
    the shares of the demonstration face's and the candidate's outlines hidden, :func:`_area_range`)."""
    ratio = c.footprint.area / max(d.footprint.area, 1e-9)
    lo, hi = _area_range(hidden[0], hidden[1], cfg)
    ok_area = lo <= ratio <= hi
    if ok_area and ratio < cfg.area_range[0]:  # passes only as a part of the face: it must fit in it
        fc, fd = c.footprint, d.footprint
        ok_area = fc.length <= _PART_FITS * fd.length and fc.width <= _PART_FITS * fd.width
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


def _unhidden(d: Candidate, c: Candidate, seg: Segmentation, hidden_d: float, pose: PerceivedPose, checks: dict,
              cfg: RegisterConfig) -> PerceivedPose:
    """``pose`` of a candidate whose top face the new view shows only in part: ``checks["hidden"]`` records
    the hidden share of its outline; it is placed as the demonstration's face fitted to the rim that is seen
    (``checks["centre_from"] = "rim"``), not at the centroid of what is seen (which lies off the centre,
    away from the hidden part): a cylinder as the disc of its radius
    (:func:`~tbbf_planner.perception.occlusion.rim_centre`, which refuses a rim the disc does not fit), also
    where the demonstration showed its top only in part (its radius fitted there holds: a mug 41 % hidden
    behind a bottle was placed 13.9 mm off at its centroid, 1.8 mm off by its rim; spoon com 1414); a box,
    where the demonstration showed its top whole, as the rectangle of its sides holding the seen face
    (:func:`~tbbf_planner.perception.occlusion.rect_pose`; its yaw on the half-turn nearest the SIFT one,
    else the pose's)."""
    from tbbf_planner.perception.occlusion import rect_pose, rim_centre

    hidden = seg.hidden_fraction(c)
    if hidden < cfg.hidden_from:
        return pose
    checks["hidden"] = hidden
    if hidden_d >= cfg.hidden_from and d.footprint.kind != "cylinder":
        return pose  # a box's fit needs the demonstration face's whole sides; a disc's radius needs no more
    if d.footprint.kind == "box":
        fd = d.footprint
        fit = rect_pose(seg, c, fd.length, fd.width, pose.footprint["yaw"])
        if fit is None:
            return pose
        x, y, th = fit
        ref = checks.get("yaw_sift", pose.yaw)
        yaw = wrap_angle(th + math.pi * round((ref - th) / math.pi))
        checks["centre_from"] = "rim"
        checks["centroid_seen"] = [pose.x, pose.y]
        fp = {**pose.footprint, "x": x, "y": y, "yaw": wrap_angle(th + math.pi * round(-th / math.pi)),
              "kind": "box", "length": fd.length, "width": fd.width, "area": fd.length * fd.width,
              "elongation": fd.elongation}
        return PerceivedPose(x, y, yaw, pose.height, fp)
    r = d.footprint.radius
    xy = rim_centre(seg, c, r)
    if xy is None:
        return pose
    checks["centre_from"] = "rim"
    checks["centroid_seen"] = [pose.x, pose.y]
    fp = {**pose.footprint, "x": xy[0], "y": xy[1], "kind": "cylinder", "radius": r, "length": 2 * r, "width": 2 * r,
          "area": math.pi * r * r, "elongation": 1.0}
    return PerceivedPose(xy[0], xy[1], pose.yaw, pose.height, fp)


def _feature_mask(c: Candidate) -> np.ndarray:
    """Where SIFT looks: the top face grown by 2 pixels (its band of heights is narrow, for the footprint's
    sake; the features near its edge still belong to it), inside the candidate."""
    import cv2

    return (cv2.dilate(c.top_mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0) & c.mask


def _identify(d: Candidate, fd: Features, seg_new: Segmentation, feats_new: dict[int, Features],
              cfg: RegisterConfig, name: str, hidden_d: float = 0.0
              ) -> tuple[list[tuple[Candidate, Match]], list[Candidate]]:
    """The candidates that pass the filter, with their matches, best first; and the filtered-out ones
    (``hidden_d``: the share of the demonstration face's outline hidden)."""
    scored, rejected = [], []
    for c in seg_new.candidates:
        if not _passes(d, c, cfg, (hidden_d, seg_new.hidden_fraction(c))):
            rejected.append(c)
            continue
        if c.index not in feats_new:
            td = topdown(seg_new.view, seg_new.plane, _feature_mask(c), c.height, c.footprint.corners())
            feats_new[c.index] = features(td)
        scored.append((c, match_views(fd, feats_new[c.index], seed=cfg.seed)))
    scored.sort(key=lambda cm: -cm[1].inliers)
    logger.debug("%s: candidates %s", name, [(c.index, m.inliers) for c, m in scored])
    return scored, rejected


def _decide(d: Candidate, scored: list[tuple[Candidate, Match]], cfg: RegisterConfig, hidden_d: float = 0.0,
            hidden_of=None):
    """(method, chosen [(cand, match)], confidence, alternatives) from the scored candidates (``hidden_d``,
    ``hidden_of(candidate)``: the hidden shares of the faces' outlines, for :func:`_shape_distance`)."""
    def shape(c: Candidate) -> float:
        hc = 0.0 if hidden_of is None else hidden_of(c)
        return _shape_distance(d, c, hidden_d >= cfg.hidden_from, hc >= cfg.hidden_from)

    alts = [{"candidate": c.index, "inliers": m.inliers, "shape_distance": shape(c)} for c, m in scored]
    if scored and scored[0][1].inliers >= cfg.min_inliers:
        best = scored[0][1].inliers
        # the contenders: the best and every runner-up about as well supported
        close = [cm for cm in scored if cm is scored[0] or (cm[1].inliers >= 3 and (
            cm[1].inliers >= cfg.ambiguity_ratio * best or best - cm[1].inliers < cfg.inlier_margin))]
        # among them, one whose shape and colour are far worse than another's is none: a few chance
        # inliers on a similar texture of another shape neither make a match ambiguous nor win it
        s_min = min(shape(c) for c, _ in close)
        tied = [cm for cm in close if shape(cm[0]) <= s_min + cfg.shape_gate]
        if tied[0][1].inliers >= cfg.min_inliers:
            lead = tied[0][1].inliers
            second = max((m.inliers for c, m in scored if c is not tied[0][0]), default=0)
            conf = max(0.0, 1.0 - second / lead) * min(1.0, lead / (3.0 * cfg.min_inliers))
            return "sift", tied, conf, alts
    by_shape = sorted(scored, key=lambda cm: shape(cm[0]))
    if not by_shape or shape(by_shape[0][0]) > cfg.shape_max:
        return "shape", [], 0.0, alts
    s0 = shape(by_shape[0][0])
    tied = [cm for cm in by_shape if shape(cm[0]) <= s0 + cfg.shape_margin]
    s1 = shape(by_shape[1][0]) if len(by_shape) > 1 else s0 + 1.0
    conf = float(np.clip((s1 - s0) / (s1 + 1e-9), 0.0, 1.0))
    return "shape", [(c, None) for c, _ in tied], conf, alts


def _segment(backend: MaskBackend, view: View, where: str, file: str | None) -> Segmentation:
    try:
        return backend.segment(view)
    except ValidationError as exc:
        raise ValidationError(exc.message, file=file if exc.file is None else exc.file,
                              field=f"{where}.{exc.field}" if exc.field else where, expected=exc.expected) from None


def _object_heights(groups: dict, prompts: list[Prompt]) -> dict[str, float | None]:
    """RGB-only: object -> its top's height as the demonstration shows it (a Grasp's, else the median of
    its Use contacts'; :func:`~tbbf_planner.perception.rgb_only.prompt_heights`), None if it shows none."""
    from tbbf_planner.perception.rgb_only import prompt_heights

    by_seg = {p.segment: h for p, h in zip(prompts, prompt_heights(prompts))}
    out = {}
    for name, (ps, _, _, _) in groups.items():
        grasp = [by_seg[p.segment] for p in ps if p.therblig.code == "G" and by_seg[p.segment] is not None]
        use = [by_seg[p.segment] for p in ps if p.therblig.code == "U" and by_seg[p.segment] is not None]
        out[name] = float(np.median(grasp)) if grasp else (float(np.median(use)) if use else None)
    return out


def _pending(groups, seg_d: Segmentation, seg_n: Segmentation, cfg: RegisterConfig, rgb_heights, notes, objects):
    """The prompted objects found in the demonstration, each with its candidates scored (:func:`_identify`);
    the others go to ``objects`` as not in the demonstration (or, RGB-only, of unknown height)."""
    from tbbf_planner.perception.rgb_only import at_height, realise

    pending, feats_new, by_height = [], {}, {}
    for name, (ps, ci, tied, shared) in groups.items():
        pd = [p.to_dict() for p in ps]
        if shared:  # its prompts lie only on objects other objects' prompts claim
            objects[name] = ObjectRegistration(name, pd, ObjectStatus.NOT_FOUND, demo_candidate=ci)
            notes.append(f"{name}: its prompts at frames {[p.frame for p in ps]} lie only on objects that other "
                         "objects' prompts select more; it is not registered")
            continue
        if tied:
            objects[name] = ObjectRegistration(name, pd, ObjectStatus.AMBIGUOUS,
                                               alternatives=[{"demo_candidate": c} for c in tied])
            notes.append(f"{name}: its prompts select demonstration candidates {tied} with equal votes")
            continue
        if ci is None:
            objects[name] = ObjectRegistration(name, pd, ObjectStatus.NOT_IN_DEMO)
            notes.append(f"{name}: no object under the hand at frames {[p.frame for p in ps]} of the demonstration")
            continue
        d, seg_obj, feats = seg_d.candidates[ci], seg_n, feats_new
        if rgb_heights is not None:  # RGB-only: the object as a prism of the height the demonstration shows
            h = rgb_heights[name]
            d = None if h is None else at_height(seg_d.view, seg_d.plane, d, h)
            if d is None:
                objects[name] = ObjectRegistration(name, pd, ObjectStatus.NOT_FOUND, demo_candidate=ci)
                notes.append(f"{name}: no depth, and the demonstration does not show its height (no Grasp of it, "
                             "no Use touching it)")
                continue
            seg_obj, feats = by_height.setdefault(round(h, 4), (realise(seg_n, h), {}))
        fd = features(topdown(seg_d.view, seg_d.plane, _feature_mask(d), d.height, d.footprint.corners()))
        hidden_d = seg_d.hidden_fraction(seg_d.candidates[ci])
        pending.append((name, pd, ci, d, fd, _identify(d, fd, seg_obj, feats, cfg, name, hidden_d)[0], seg_obj,
                        hidden_d))
    return pending


def _hiding(d: Candidate, seg: Segmentation, reg: ObjectRegistration, cfg: RegisterConfig, used: set[int]) -> str:
    """The end of a not-found note: the taller objects of the new view that could hide ``d``'s top face
    (:func:`~tbbf_planner.perception.occlusion.hiding_places`, kept in ``reg.match["hidden_behind"]``)."""
    from tbbf_planner.perception.occlusion import hiding_places

    places = hiding_places(seg, d.height, d.footprint.area, part_tol=max(cfg.height_tol, cfg.height_rel * d.height),
                           taken=frozenset(used))
    reg.match["hidden_behind"] = places
    p0 = places[0] if places else {}
    parts = f"; candidates {p0['parts']} of its height beside them" if p0.get("parts") else ""
    return "".join([f"; it may be hidden behind candidate(s) {p0['candidates']} ({p0['pieces_px']} px at its "
                    f"height along their edge{parts}, {1e4 * p0['hidden_area']:.0f} cm^2 of the plane at its height "
                    "behind them)" if places else "; nothing taller in the new image could hide it (absent, "
                    "or out of view)",
                    "".join(f", or {p['candidates']}" for p in places[1:])])


def _choose(pending, cfg: RegisterConfig, notes, objects) -> set[int]:
    """Decide each pending object's candidate, best-supported first; returns the candidates taken."""
    used: set[int] = set()
    # the best-supported objects choose first; a candidate one object took is no other's
    pending.sort(key=lambda it: -(it[5][0][1].inliers if it[5] else 0))
    for name, pd, ci, d, fd, scored, seg_obj, hidden_d in pending:
        method, chosen, conf, alts = _decide(d, [cm for cm in scored if cm[0].index not in used], cfg, hidden_d,
                                             seg_obj.hidden_fraction)
        shape = d.footprint.kind
        sym = math.pi if shape == "box" else 0.0
        reg = ObjectRegistration(name, pd, ObjectStatus.NOT_FOUND, demo_candidate=ci, demo_pose=_pose(d),
                                 shape=shape, symmetry=sym, method=method, alternatives=alts,
                                 match={"keypoints_demo": len(fd.xy)})
        if not chosen and alts:
            notes.append(f"{name}: no candidate of the new image has its area, height and shape (the nearest in "
                         f"shape at distance {min(a['shape_distance'] for a in alts):.2f} > {cfg.shape_max})"
                         + _hiding(d, seg_obj, reg, cfg, used))
        elif not chosen:
            notes.append(f"{name}: no candidate of the new image has its area and height"
                         + _hiding(d, seg_obj, reg, cfg, used))
        else:
            c, m = chosen[0]
            pose, checks = _new_pose(d, c, m)
            pose = _unhidden(d, c, seg_obj, hidden_d, pose, checks, cfg)
            reg.candidate, reg.new_pose, reg.confidence = c.index, pose, float(conf)
            reg.match = {**(m.to_dict() if m is not None else {}), **checks}
            reg.status = ObjectStatus.OK if len(chosen) == 1 else ObjectStatus.AMBIGUOUS
            used.add(c.index)
            if len(chosen) > 1:
                reg.confidence = 0.0
                for a in reg.alternatives:
                    for c2, m2 in chosen[1:]:
                        if a["candidate"] == c2.index:
                            p2, ch2 = _new_pose(d, c2, m2)
                            a["pose"] = _unhidden(d, c2, seg_obj, hidden_d, p2, ch2, cfg).to_dict()
                            used.add(c2.index)
                notes.append(f"{name}: ambiguous between candidates {[c.index for c, _ in chosen]}")
        objects[name] = reg
    return used


def register_views(demo_view: View, new_view: View, prompts: list[Prompt], *, backend: MaskBackend | None = None,
                   config: RegisterConfig | None = None, files: tuple[str | None, str | None] = (None, None),
                   corrector=None) -> Registration:
    """Register the prompted objects of ``demo_view`` in ``new_view`` (module docstring).

    ``corrector`` (a :class:`~tbbf_planner.perception.correct.Corrector`, default none: the prompts as
    given) corrects the prompts on the demonstration's segmentation first; the registration then selects
    with the corrected prompts, and records the correction (``Registration.correction``, which keeps the
    prompts as given) beside them.

    Without depth in either view and no ``backend`` given, both views take the RGB-only path
    (:mod:`~tbbf_planner.perception.rgb_only`): objects whose height the demonstration shows are
    registered, the others are reported not found; obstacles get no height (NaN).

    Raises:
        ValidationError: an image perception cannot use (wrong size, blank, no depth for a depth backend, no
            table plane); its field starts with ``demo.`` or ``new_image.`` and its file is from ``files``.
    """
    t0 = time.perf_counter()
    rgb_only = backend is None and (demo_view.depth is None or new_view.depth is None)
    if rgb_only:
        from tbbf_planner.perception.rgb_only import RGBOnlyBackend

        backend = RGBOnlyBackend()
    backend = backend or ClassicalBackend()
    cfg = config or RegisterConfig()
    seg_d = _segment(backend, demo_view, "demo", files[0])
    seg_n = _segment(backend, new_view, "new_image", files[1])
    correction, objects, notes, amb = None, {}, [], []
    given, tools = prompts, grasped_tools(prompts, _select(prompts, seg_d, cfg), seg_d.candidates)
    prompts = held_tool_prompts(given, tools, demo_view.X_WB, demo_view.camera)
    if corrector is not None:  # fitted on the hand's prompts: a held tool's ends are not where its hand is
        correction = corrector.correct(given, seg_d)
        correction_doc = {**correction.to_dict(), "prompts_given": [p.to_dict() for p in given]}
        prompts = [c if t.made == "hand" else t for t, c in zip(prompts, correction.prompts)]
    groups = _group(prompts, _select(prompts, seg_d, cfg, amb), notes, amb)
    if rgb_only:
        notes.append("RGB-only: no depth; heights from the demonstration's keyframes, the table plane from the "
                     "calibration (z = 0 of W)")
    pending = _pending(groups, seg_d, seg_n, cfg, _object_heights(groups, prompts) if rgb_only else None, notes,
                       objects)
    used = _choose(pending, cfg, notes, objects)
    objects = [objects[name] for name in groups]
    shared = {}
    for o in objects:
        if o.demo_candidate is not None:
            shared.setdefault(o.demo_candidate, []).append(o.name)
    notes += [f"{', '.join(names)}: the prompts of these objects select the same object of the demonstration"
              for names in shared.values() if len(names) > 1]
    obstacles = ([Obstacle(c.index, c.footprint.to_dict(), math.nan) for c in seg_n.candidates if c.index not in used]
                 if rgb_only else covering_obstacles(seg_n, used))  # the whole object the view shows
    status = (RegistrationStatus.AMBIGUOUS if any(o.status == ObjectStatus.AMBIGUOUS for o in objects)
              else RegistrationStatus.OK if all(o.status == ObjectStatus.OK for o in objects)
              else RegistrationStatus.INCOMPLETE)
    planes = {"demo": seg_d.plane.to_dict(), "new": seg_n.plane.to_dict()}
    if correction is not None and cfg.undo_shift and correction.status == "ok" and correction.shift_support >= 2:
        _undo_shift(objects, obstacles, correction)
        correction_doc["undone_in_poses"] = True
    return Registration(status, objects, obstacles, backend.name, planes, time.perf_counter() - t0, notes,
                        segmentations=(seg_d, seg_n), correction=None if correction is None else correction_doc)


def _undo_shift(objects: list[ObjectRegistration], obstacles: list[Obstacle], corr) -> None:
    """Map every perceived pose back through the correction's shared shift and turn (in place): a point
    seen at p lies at c + R(-theta) (p - t - c) (c the turn's centre; the inverse of the correction's map)."""
    t = np.asarray(corr.shift_mm) / 1e3
    th = math.radians(corr.turn_deg)
    qc = np.asarray(corr.center_mm) / 1e3  # the turn's centre
    c, s = math.cos(-th), math.sin(-th)
    R = np.array([[c, -s], [s, c]])

    def back(x: float, y: float) -> tuple[float, float]:
        p = R @ (np.array([x, y]) - t - qc) + qc
        return float(p[0]), float(p[1])

    def pose(pp: PerceivedPose | None) -> PerceivedPose | None:
        if pp is None:
            return None
        x, y = back(pp.x, pp.y)
        fp = {**pp.footprint, "x": x, "y": y}
        return PerceivedPose(x, y, wrap_angle(pp.yaw - th), pp.height, fp)

    for o in objects:
        o.demo_pose, o.new_pose = pose(o.demo_pose), pose(o.new_pose)
        for a in o.alternatives:
            if "pose" in a:
                a["pose"] = pose(PerceivedPose(**a["pose"])).to_dict()
    obstacles[:] = [moved_obstacle(ob, back) for ob in obstacles]
