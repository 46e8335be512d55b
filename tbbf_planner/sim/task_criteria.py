"""Success criteria of a task from its script (:class:`tbbf_planner.data.tasks.TaskSpec`) and, when given,
the demonstration's effects (:func:`tbbf_planner.sim.effects.demo_effects`).

:func:`criteria_for_task` writes down what a run of ``task`` in ``scene`` along ``traj`` must achieve:

* no object outside the task's own objects (distractors, clutter) is touched;
* each Use segment of the trajectory, matched in order to the script's Use steps, gets a force band from
  the step's nominal force (below); a trajectory with another number of Use segments than the script has
  Use steps, or than the demonstration's effects have Uses (a predicted segmentation that split or
  merged a Use), cannot be matched, and the report fails its ``use_steps`` criterion instead of judging
  without force bands and effects;
* the band of a Use step comes from
  the step's nominal normal force ``F`` (``params['force']``; with ``effects`` also a scoop's
  ``params['scoop_force']``, N):

  - ``strokes`` / ``circles`` (sustained contact): ``[F (1 - rel_tol), F (1 + rel_tol)] sqrt(1 + mu²)``
    (``mu`` the step's sliding friction, ``params['mu']``: a band is on the contact force's magnitude,
    the normal force and the friction of a sliding tool together) over the
    interval in which the trajectory plans the contact (its planned contact force, ``wrench_W``, at or
    above ``F / 2``: a Use segment also holds the tool's descent and lift-off, which take a third of
    it or more in a demonstration) without its first and last ``edge_fraction``; if the plan has no
    such contact over at least ``min_contact_share`` of the segment, over the whole segment without
    its first and last ``edge_fraction`` (a plan that does not press fails there);
  - ``press`` (short presses within the segment) and a scoop: the segment's PEAK force must lie in
    ``[F (1 - rel_tol), F (1 + rel_tol)]`` — the press must reach the force, and not exceed it (a press
    that never touches fails);
  - ``tilt`` / ``flip`` (no intended contact): ``[0, no_contact_max]``.

Without ``effects`` (the weaker check, logged as such) the bands are on the net contact force of the
whole environment on the hand, and every grasped object must end where the plan itself releases it
(:func:`~tbbf_planner.sim.simulate.default_criteria`), which moves with the plan's grasp.

With ``effects`` (the demonstration's, ``demo_effects(demo, demo.segments)``), the judge compares the run
with what the demonstration did, in the frame of the object acted on:

* the force bands are on the contact force between the robot side and the Use's object
  (``UseBand.on_object``: pressing the table beside the paper is 0 N on the paper), narrowed to the
  demonstration: a sustained band is the nominal band intersected with ``[1 - demo_rel, 1 + demo_rel]``
  times the demonstrated median contact force away from the touch-down and lift-off, widened to hold
  the central ``min_fraction`` of the demonstrated force (a band its own demonstration does not meet
  is no band); a peak band the nominal band intersected with ``[peak_lo, peak_hi]`` times the
  demonstrated peak (a 10-Hz recording samples a 0.2-s press's peak low; the simulated force loop
  overshoots it);
* a sustained band is judged where the plan presses, with the share it may leave out bounded by the
  demonstration's. Precisely, with ``f`` the demonstration's per-frame force on the object
  (``effects``' ``force["series"]``, 0 N where its tool is not in contact) and the plan's planned
  contact force ``|wrench_W[:3]|``:

  - the demonstration's window is its span from the first to the last frame with ``f >= F / 2``, less
    ``edge_fraction`` at each end (the same rule that gives the band's interval on the plan); its
    pressed frames are the window's frames with ``f`` at least :data:`PRESS_LEVEL` of the window's 90th
    percentile; the band is ``[max(lo, min(m (1 - demo_rel), q_lo)), min(hi, max(m (1 + demo_rel),
    q_hi))]``, ``[lo, hi]`` the nominal band, ``m`` the pressed frames' median, ``q_lo``/``q_hi`` their
    quantiles at ``(1 -/+ min_fraction) / 2``;
  - the plan presses where its planned force is at least the band's floor (``UseBand.pressed``); it may
    leave out at most ``max_skip`` of the interval: the share of the demonstration's window frames below
    the floor, plus one frame per change between pressing and not in the window (half a frame for the
    10-Hz sampling, half for the plan's 0.05-s low-pass of its contact force);
  - judged are the samples where the plan presses, less the first and last ``edge_fraction`` of each of
    its pressed spans that begin or end inside the interval (a stroke's touch-down and lift-off, where
    the force rises and falls, as the interval leaves out the Use's); every sample by which the plan's
    pressed share falls short of ``1 - max_skip`` counts as out of band. The fraction in band of the
    judged samples must reach ``min_fraction``: a plan that plans no contact, or plans it and gets 0 N,
    fails; a brush lifted on its return strokes (0 N planned and demonstrated) is judged on its strokes
    (without ``effects``, or without the series, every sample of the interval is judged);
* each Use gets its task effect (:class:`~tbbf_planner.sim.criteria.UseEffect`): a press's spot within
  ``spot_tol`` of the demonstrated spot, a stroke's area covered to ``min_cover`` of the demonstrated
  raster, a tilt to the demonstrated angle less ``tilt_tol_deg`` with its pour point over the opening
  and within ``spot_tol`` of the demonstrated one, a dip that touches the container's content with the
  demonstration's scoop point (fixed in the tool's frame) inside its opening, within ``spot_tol`` of the
  demonstrated spot;
* every released object must end at the demonstration's final pose relative to its support
  (:class:`~tbbf_planner.sim.criteria.PlacedPose`, ``place_tol`` m, ``place_angle_deg``) instead of the
  plan's own final pose.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tbbf_planner.sim.criteria import EFFECT_KINDS, PlacedPose, SuccessCriteria, UseBand, UseEffect
from tbbf_planner.transfer.symmetry import yaw_symmetry

__all__ = ["criteria_for_task"]

log = logging.getLogger(__name__)

#: m, a container's opening is its rim's radius less this (the wall).
RIM_MARGIN = 0.005
#: a demonstration's frame presses where its force is at least this share of its window's 90th percentile.
PRESS_LEVEL = 0.5


def criteria_for_task(task, scene, traj, *, effects: Mapping[str, Any] | None = None, rel_tol: float = 0.5,
                      edge_fraction: float = 0.15, no_contact_max: float = 5.0, min_fraction: float = 0.9,
                      min_contact_share: float = 0.3, demo_rel: float = 0.35, peak_lo: float = 0.6,
                      peak_hi: float = 1.5, spot_tol: float = 0.01, min_cover: float = 0.9,
                      tilt_tol_deg: float = 10.0, place_tol: float = 0.01, place_angle_deg: float = 5.0,
                      **kw) -> SuccessCriteria:
    """The criteria of the module docstring.

    Args:
        task: a :class:`~tbbf_planner.data.tasks.TaskSpec` or a task name.
        scene: the new :class:`~tbbf_planner.scene.Scene`; traj: the :class:`TimedTrajectory` to check.
        effects: the demonstration's effects (:func:`~tbbf_planner.sim.effects.demo_effects`); None for
            the weaker check from the script alone.
        rel_tol: relative half-width of a nominal band; edge_fraction: share of the contact interval (or
            of the Use segment) left out at each end for sustained-contact bands; no_contact_max: N, the
            band's top for Use steps without intended contact; min_fraction: of each band;
            min_contact_share: the shortest planned contact, as a share of its segment, that sets a
            band's interval.
        demo_rel, peak_lo, peak_hi: the bands narrowed to the demonstration (module docstring).
        spot_tol: m; min_cover: share of the demonstrated raster; tilt_tol_deg: deg; place_tol: m;
            place_angle_deg: deg — the task-effect thresholds.
        kw: passed on to :class:`SuccessCriteria` (``max_tracking_error``, ...).
    """
    from tbbf_planner.data.tasks import get_task
    from tbbf_planner.sim.simulate import _seg_times, default_criteria
    from tbbf_planner.therbligs import Therblig

    spec = get_task(task) if isinstance(task, str) else task
    base = default_criteria(scene, traj)
    own = set(spec.object_names)
    untouchable = tuple(n for n in scene.object_names if n not in own and n in base.untouchable)
    steps = [s for s in spec.steps if s.therblig is Therblig.USE]
    segs = [st for st in _seg_times(traj) if st[1] == Therblig.USE.code]
    uses = None
    if effects is not None:
        uses = list(effects.get("uses", []))
    else:
        log.warning("criteria for %s without the demonstration's effects: force bands on the whole environment "
                    "and the plan's own final poses only (a weaker check: no press spot, covered area, tilt or "
                    "placement)", spec.name)
    bands, effs = [], []
    matched = len(steps) == len(segs) and (uses is None or len(uses) == len(segs))
    if not matched:  # the report fails ``use_steps``: neither bands nor effects can be matched to the Uses
        log.warning("task %s has %d Use steps%s but the trajectory %d Use segments: no force bands or effects "
                    "(use_steps fails)", spec.name, len(steps),
                    "" if uses is None else f" and its demonstration {len(uses)} Uses", len(segs))
    else:
        for k, (step, (i, _code, obj, a, b)) in enumerate(zip(steps, segs)):
            eff = uses[k] if uses is not None else None
            if eff is not None and eff.get("object"):  # the object the demonstration acted on, not a binding
                obj = eff["object"]
            bands.append(_band(step, traj, obj, i, a, b, eff, rel_tol=rel_tol, edge_fraction=edge_fraction,
                               no_contact_max=no_contact_max, min_fraction=min_fraction,
                               min_contact_share=min_contact_share, demo_rel=demo_rel, peak_lo=peak_lo,
                               peak_hi=peak_hi))
    if uses is not None and matched:
        for (i, _code, _obj, a, b), eff in zip(segs, uses):
            if eff.get("kind") in EFFECT_KINDS:
                effs.append(_effect(scene, eff, i, a, b, spot_tol=spot_tol, min_cover=min_cover,
                                    tilt_tol_deg=tilt_tol_deg))
    placements = _placements(scene, effects, place_tol, place_angle_deg) if effects is not None else ()
    placed = {p.obj for p in placements}
    targets = tuple(t for t in base.targets if t.obj not in placed)
    meta = {"task": spec.name, "rel_tol": rel_tol, "edge_fraction": edge_fraction,
            "effects": effects is not None, "use_steps": len(steps), "use_segments": len(segs)}
    if uses is not None:
        meta["demo_uses"] = len(uses)
    return SuccessCriteria(targets=targets, use_bands=tuple(bands), untouchable=untouchable, meta=meta,
                           effects=tuple(effs), placements=placements, **kw)


def _band(step, traj, obj, i, a, b, eff, *, rel_tol, edge_fraction, no_contact_max, min_fraction,
          min_contact_share, demo_rel, peak_lo, peak_hi) -> UseBand:
    """The force band of one Use step (module docstring); ``eff`` its demonstrated effect or None."""
    P = step.params
    scoop = eff is not None and "scoop_force" in P  # a scoop touches the content: with effects only
    force = float(P.get("force", P["scoop_force"] if scoop else 0.0))
    lo, hi = force * (1 - rel_tol), force * (1 + rel_tol)
    demo_f = (eff or {}).get("force")
    on_obj = eff is not None and obj is not None
    if step.motion in ("strokes", "circles") and force > 0:
        t0, t1 = _planned_contact(traj, a, b, 0.5 * force)
        if t1 - t0 < min_contact_share * (b - a):
            t0, t1 = a, b
        edge = edge_fraction * (t1 - t0)
        slide = math.hypot(1.0, float(P.get("mu", 0.0)))  # the force's magnitude per newton of normal force
        lo, hi = lo * slide, hi * slide
        pressed, max_skip = None, 0.0
        if demo_f is not None:
            med, q_lo, q_hi, window = _demo_pressed(demo_f, 0.5 * force, edge_fraction, min_fraction)
            lo = max(lo, min(med * (1 - demo_rel), q_lo))
            hi = max(min(hi, max(med * (1 + demo_rel), q_hi)), lo)
            if window.size:
                below = window < lo
                # a frame's slack per change between pressing and not: its 10-Hz sampling (half a frame) and
                # the plan's low-pass of its contact force (``TimingConfig.contact_filter_s``, 0.05 s)
                max_skip = min(1.0, float(below.mean()) + np.count_nonzero(np.diff(below)) / window.size)
                pressed = _planned_spans(traj, t0 + edge, t1 - edge, lo)
        return UseBand(t0 + edge, t1 - edge, lo, max(hi, lo), min_fraction, obj, i, on_object=on_obj,
                       pressed=pressed, max_skip=max_skip, stroke_edge=edge_fraction if pressed else 0.0)
    if force > 0 and (step.motion == "press" or scoop):
        if demo_f is not None:
            lo, hi = max(lo, demo_f["max"] * peak_lo), min(hi, demo_f["max"] * peak_hi)
        return UseBand(a, b, lo, max(hi, lo), min_fraction, obj, i, peak=True, on_object=on_obj)
    return UseBand(a, b, 0.0, no_contact_max, min_fraction, obj, i)


def _demo_pressed(demo_f: Mapping, f_on: float, edge_fraction: float,
                  min_fraction: float) -> tuple[float, float, float, np.ndarray]:
    """The demonstrated force where the demonstration presses, from its per-frame force ``demo_f["series"]``
    (:func:`~tbbf_planner.sim.effects.demo_effects`) on the window a band's interval takes on a plan: from
    its first to its last frame at or above ``f_on`` N, less ``edge_fraction`` of that span at each end.
    Returns ``(median, q_lo, q_hi, window)``: the median force over the window's frames whose force is at
    least :data:`PRESS_LEVEL` of the window's 90th percentile, its quantiles at ``(1 -/+ min_fraction) / 2``
    (the central ``min_fraction`` of what the demonstration pressed with) and the window's forces; without
    a series (or a frame at ``f_on``), ``core_p50`` three times and an empty window."""
    series = np.asarray(demo_f.get("series") or [], dtype=float)
    idx = np.flatnonzero(series >= f_on)
    if idx.size < 2:
        med = float(demo_f.get("core_p50", demo_f["p50"]))
        return med, med, med, np.zeros(0)
    edge = edge_fraction * (idx[-1] - idx[0])
    window = series[int(math.ceil(idx[0] + edge)):int(math.floor(idx[-1] - edge)) + 1]
    on = window[window >= PRESS_LEVEL * np.percentile(window, 90)]
    q_lo, q_hi = np.percentile(on, [50.0 * (1 - min_fraction), 50.0 * (1 + min_fraction)])
    return float(np.median(on)), float(q_lo), float(q_hi), window


def _planned_spans(traj, t0: float, t1: float, f_min: float) -> tuple[tuple[float, float], ...] | None:
    """The half-open spans (s) of ``[t0, t1)`` in which the planned contact force ``|wrench_W[:3]|`` is at
    least ``f_min`` N, each trajectory sample standing for the half sample interval either side of it;
    None if the trajectory plans no wrench."""
    W = getattr(traj, "wrench_W", None)
    if W is None:
        return None
    t = np.asarray(traj.t, dtype=float)
    on = np.linalg.norm(np.asarray(W)[:, :3], axis=1) >= f_min  # the runs, then cut to [t0, t1)
    mid = np.r_[t[0], 0.5 * (t[1:] + t[:-1]), t[-1]]  # sample k stands for [mid[k], mid[k + 1])
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    return tuple((max(float(mid[a]), t0), min(float(mid[b]), t1)) for a, b in zip(edges[::2], edges[1::2])
                 if min(float(mid[b]), t1) > max(float(mid[a]), t0))


def _effect(scene, eff: Mapping, i: int, a: float, b: float, **tol) -> UseEffect:
    """The :class:`UseEffect` of one demonstrated effect on the trajectory's Use segment ``i`` ``[a, b)``."""
    tgt = scene.object(eff["object"]).spec
    opening = None
    if eff["kind"] in ("tilt", "dip"):
        half = tgt.size[0] if tgt.shape == "cylinder" else 0.5 * min(np.ptp(tgt.hull_points_O()[:, :2], axis=0))
        opening = float(half) - RIM_MARGIN
    tool = scene.object(eff["tool"]).spec
    return UseEffect(eff["kind"], eff["object"], eff["tool"], a, b, dict(eff), tool.hull_points_O(),
                     tgt.hull_points_O(), i, opening=opening, target_symmetry=yaw_symmetry(tgt),
                     tool_symmetry=yaw_symmetry(tool), **tol)


def _placements(scene, effects: Mapping, tol: float, angle: float) -> tuple[PlacedPose, ...]:
    """A :class:`PlacedPose` per demonstrated release (the last one of each object)."""
    last = {p["object"]: p for p in effects.get("placements", [])}
    out = []
    for obj, p in last.items():
        spec = scene.object(obj).spec
        H = spec.hull_points_O()
        sym = spec.shape if spec.shape in ("box", "cylinder") else "none"
        support = p.get("support")
        s_sym = yaw_symmetry(scene.object(support).spec) if support else 2 * math.pi
        out.append(PlacedPose(obj, support, p["X_SO"], tuple(0.5 * (H.min(axis=0) + H.max(axis=0))), sym,
                              tol, angle, s_sym))
    return tuple(out)


def _planned_contact(traj, a: float, b: float, f_min: float) -> tuple[float, float]:
    """First and last time in ``[a, b)`` at which the planned contact force ``|wrench_W[:3]|`` is at least
    ``f_min`` N; ``(a, a)`` if never (or the trajectory plans no wrench)."""
    W = getattr(traj, "wrench_W", None)
    if W is None:
        return a, a
    t = np.asarray(traj.t)
    m = (t >= a) & (t < b) & (np.linalg.norm(np.asarray(W)[:, :3], axis=1) >= f_min)
    if not m.any():
        return a, a
    return float(t[m][0]), float(t[m][-1])
