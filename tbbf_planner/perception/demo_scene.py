"""The demonstration's scene as its image shows it, and the binding of segments to it: the record-free front.

A demonstration from a person carries its states, its image and the camera's calibration, not a list of
the objects on the table. The binding step (which object each segment acts on,
:mod:`tbbf_planner.transfer.binding`) needs objects; here they are the ones the demonstration image shows:

1. :func:`perceive_demo_scene` segments the demonstration view with the registration's mask backend (the
   classical one on RGB-D, the RGB-only one without depth) and fits every candidate as the box or cylinder
   of its top face's footprint (``object_<k>``, ``k`` the candidate's index in that view). Nothing of the
   demonstration's scene record but its camera is read.
2. :func:`bind_on_demo_image` runs the binding rule on that perceived scene. Which object a segment acts on
   is decided there, from the TCP path and the perceived footprints alone — the paper's context matching,
   whose errors reach the registration and the plan.
   A Use done while the hand holds an object (a held tool) acts where the tool acts, not under the hand:
   :func:`held_tool_uses` carries the held object's perceived box or cylinder by the hand from its Grasp
   to the Use's keyframe (the lowest TCP in it; :mod:`~tbbf_planner.perception.prompts`) and binds the Use
   to the object under the tool's lowest ends (the top face an end lies over, within :data:`TOOL_OVER`: the
   registration's rule for its prompts; no end over any: the rule's choice stays). Ends over different
   objects leave the Use unbound (no object, the evidence lists them: ``tool_ends_over``): the
   demonstration does not show which one the tool acts on, and a guess would name the wrong object.
3. Names. Where the demonstration carries a record of its objects (a generated one does; the success
   criteria of a task speak of its objects by name), each perceived object the binding chose is given the
   name of the recorded object whose centre is nearest its own, one to one and within
   ``max(footprint radius, NAME_TOL)``; an object no record entry explains keeps ``object_<k>``. The names
   are labels: which candidate a segment is bound to, and every pose and shape the planner gets, stay the
   perceived ones. The evidence of every binding says which perceived object it chose and where its name
   came from.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PERCEIVED_PREFIX", "NAME_TOL", "TOOL_OVER", "PerceivedDemoScene", "perceive_demo_scene",
           "record_names", "held_tool_uses", "bind_on_demo_image"]

log = logging.getLogger(__name__)

#: the name of a perceived demonstration object: this and its candidate index in the demonstration view
PERCEIVED_PREFIX = "object_"
#: m, the least distance within which a recorded object's centre names a perceived one
NAME_TOL = 0.03
#: kg, the mass given to a perceived object for the binding (the rule reads footprints only)
_MASS = 0.2
#: m, the least height of a fitted object (a sheet of paper; RGB-only footprints have none)
_MIN_HEIGHT = 0.002
#: m, a held tool's end this near a footprint lies over it (the registration's rule for its prompts)
TOOL_OVER = 0.01


@dataclass(frozen=True, eq=False)
class PerceivedDemoScene:
    """The demonstration's objects as perceived: ``scene`` (a :class:`~tbbf_planner.scene.Scene`, the camera
    of the demonstration, one fitted object per candidate) and the backend's ``segmentation`` of the view."""

    scene: Any
    segmentation: Any


def _backend_for(demo, backend):
    if backend is not None:
        return backend
    if demo.depth is None:
        from tbbf_planner.perception.rgb_only import RGBOnlyBackend

        return RGBOnlyBackend()
    from tbbf_planner.perception.segment import ClassicalBackend

    return ClassicalBackend()


def perceive_demo_scene(demo, backend=None) -> PerceivedDemoScene:
    """Segment ``demo``'s image and fit its objects (module docstring, step 1).

    Raises:
        ValidationError: no image, no calibration, or an image the backend cannot use (its named errors,
            field ``demo.rgb`` / ``demo.depth`` / ..., ``image``, ``scene.camera``).
    """
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.perception.api import demo_camera
    from tbbf_planner.perception.planar import View
    from tbbf_planner.scene import ObjectSpec, Scene, SceneObject

    cam, X_WB = demo_camera(demo)
    if demo.image is None:
        raise ValidationError("the demonstration has no image", file=demo.source, field="image",
                              expected="the camera image of the scene before the task")
    try:
        from tbbf_planner.perception.self_filter import demo_robot_q, self_filtered

        seg = _backend_for(demo, backend).segment(self_filtered(View(demo.image, demo.depth, cam, X_WB),
                                                                demo_robot_q(demo)))
    except ValidationError as exc:
        raise ValidationError(exc.message, file=demo.source, field=f"demo.{exc.field or 'image'}",
                              expected=exc.expected) from None
    objects = []
    for c in seg.candidates:
        fp = c.footprint
        if fp is None:
            continue
        h = float(c.height) if np.isfinite(c.height) else 0.0
        h = max(h, _MIN_HEIGHT)
        name = f"{PERCEIVED_PREFIX}{c.index}"
        if fp.kind == "cylinder" and fp.radius > 0:
            spec = ObjectSpec(name, "cylinder", (float(fp.radius), h), _MASS)
        elif fp.length > 0 and fp.width > 0:
            spec = ObjectSpec(name, "box", (float(fp.length), float(fp.width), h), _MASS)
        else:
            continue
        objects.append(SceneObject(spec, float(fp.x), float(fp.y), float(fp.yaw)))
    log.info("demonstration image: %d objects perceived", len(objects))
    return PerceivedDemoScene(Scene(objects=tuple(objects), camera=cam, X_WB=X_WB), seg)


def record_names(perceived, record, wanted=None, tol: float = NAME_TOL) -> dict[str, str]:
    """perceived name -> recorded name (module docstring, step 3): the nearest centres first, one to one,
    each within ``max(the recorded object's footprint radius, tol)``. ``wanted``: the perceived names to
    name (default all); ``record`` None or without objects: no names."""
    if record is None or not record.objects:
        return {}
    wanted = set(o.name for o in perceived.objects) if wanted is None else set(wanted)
    pairs = []
    for p in perceived.objects:
        if p.name not in wanted:
            continue
        for r in record.objects:
            d = float(np.hypot(p.x - r.x, p.y - r.y))
            if d <= max(float(r.spec.footprint_radius), tol):
                pairs.append((d, p.name, r.name))
    out: dict[str, str] = {}
    taken: set[str] = set()
    for _, pn, rn in sorted(pairs):
        if pn not in out and rn not in taken:
            out[pn] = rn
            taken.add(rn)
    return out


def bind_on_demo_image(segments, demo, *, backend=None, file=None, under_tol: float = 0.01):
    """``segments`` (their objects unset) bound on the demonstration image's objects and named (module
    docstring, steps 1-3): a :class:`~tbbf_planner.transfer.binding.Bindings` whose decisions' evidence
    gains ``perceived_object`` and ``named_from`` (``"record"`` or ``"perception"``).

    Raises:
        ValidationError: the image cannot be perceived, or it shows no object (field ``image``).
    """
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.transfer.binding import BindingSource, Bindings, bind_segments

    seen = perceive_demo_scene(demo, backend)
    if not seen.scene.objects:
        raise ValidationError("no object is seen in the demonstration image", file=demo.source, field="image",
                              expected="the scene before the task, its objects on the table")
    segs = [dataclasses.replace(s, obj=None) for s in segments]
    bound = held_tool_uses(bind_segments(segs, demo, origin=BindingSource.GIVEN, use_rule=True, scene=seen.scene,
                                         file=file, under_tol=under_tol), demo, seen)
    chosen = {s.obj for s in bound.segments if s.obj is not None}
    names = record_names(seen.scene, demo.scene_obj() if (demo.scene or {}).get("objects") else None, chosen)
    new_segs = tuple(dataclasses.replace(s, obj=names.get(s.obj, s.obj)) for s in bound.segments)
    decisions = []
    for d in bound.decisions:
        ev = dict(d.evidence)
        if d.obj is not None:
            ev.update(perceived_object=d.obj, named_from="record" if d.obj in names else "perception")
        decisions.append(dataclasses.replace(d, obj=names.get(d.obj, d.obj), evidence=ev))
    log.info("bound %d segments on %d perceived objects (%d named from the record)", len(new_segs),
             len(seen.scene.objects), len(names))
    return Bindings(new_segs, tuple(decisions))


def _tool_ends(demo, tool, grasp_frame: int, frame: int) -> list:
    """The lowest ends of the perceived object ``tool`` held from ``grasp_frame`` at ``frame``."""
    from tbbf_planner.perception.prompts import carried_tool, pose_matrix, tool_points

    sp = tool.spec
    if sp.shape == "cylinder":
        pts = tool_points("cylinder", tool.x, tool.y, tool.yaw, 0.0, 0.0, sp.size[0], sp.size[1])
    else:
        pts = tool_points("box", tool.x, tool.y, tool.yaw, sp.size[0], sp.size[1], 0.0, sp.size[2])
    p, r = np.asarray(demo.p_WE), np.asarray(demo.rvec_WE)
    return carried_tool(pts, pose_matrix(p[grasp_frame], r[grasp_frame]), pose_matrix(p[frame], r[frame]))[1]


def _under(seen: PerceivedDemoScene, x: float, y: float, skip: str) -> str | None:
    """The perceived object whose top face (x, y) lies over, within :data:`TOOL_OVER`, other than ``skip``."""
    from tbbf_planner.perception.register import _top_xy

    seg, names = seen.segmentation, {o.name for o in seen.scene.objects}
    best, best_d = None, TOOL_OVER
    for c in seg.candidates:
        name = f"{PERCEIVED_PREFIX}{c.index}"
        xy = _top_xy(seg.view, seg, c) if name in names and name != skip else ()
        d = float(np.min(np.hypot(xy[:, 0] - x, xy[:, 1] - y))) if len(xy) else math.inf
        if d < best_d:
            best, best_d = name, d
    return best


def held_tool_uses(bound, demo, seen: PerceivedDemoScene):
    """``bound`` (the binding rule's :class:`~tbbf_planner.transfer.binding.Bindings` on ``seen``, the
    perceived demonstration scene) with each Use done holding an object bound where the held tool's ends
    are (module docstring, step 2), and the transports that take their object from it following. The decision's
    evidence gains ``keyframe``, ``tool_ends`` (x, y, z of each end, m), ``tool_ends_over`` (the perceived
    object under each, or None) and ``hand_rule`` (the perceived object the hand's position gave)."""
    segs, decisions = list(bound.segments), list(bound.decisions)
    grasp_frame: int | None = None
    for i, (s, d) in enumerate(zip(segs, decisions)):
        if s.therblig.code == "G":  # its keyframe, as the prompts take it: the lowest TCP
            grasp_frame = s.start + int(np.argmin(np.asarray(demo.p_WE)[s.start:s.stop, 2]))
        elif s.therblig.code == "RL":
            grasp_frame = None
        held = d.evidence.get("held")
        if s.therblig.code != "U" or held is None or grasp_frame is None or d.source.value != "rule":
            continue
        tool = next((o for o in seen.scene.objects if o.name == held), None)
        if tool is None:
            continue
        k = s.start + int(np.argmin(np.asarray(demo.p_WE)[s.start:s.stop, 2]))
        ends = _tool_ends(demo, tool, grasp_frame, k)
        over = [_under(seen, float(e[0]), float(e[1]), held) for e in ends]
        objs = sorted({o for o in over if o is not None})
        obj = objs[0] if len(objs) == 1 else None if objs else d.obj
        rule = {1: "the top face under the held tool's lowest ends at the Use's keyframe", 0: d.evidence.get("rule")}
        ev = {**d.evidence, "rule": rule.get(len(objs), "the held tool's lowest ends lie over several objects: "
                                                       "which one the Use acts on is not decided"),
              "keyframe": k, "hand_rule": d.obj, "tool_ends": [[round(float(v), 4) for v in e] for e in ends],
              "tool_ends_over": over}
        decisions[i] = dataclasses.replace(d, obj=obj, evidence=ev)
        segs[i] = dataclasses.replace(s, obj=obj)
    for i, d in enumerate(decisions):  # a transport takes the object of the contact segment it leads to
        j, rule = d.evidence.get("segment"), d.evidence.get("rule")
        if d.source.value == "rule" and j is not None and rule == "the object of the next contact segment":
            decisions[i] = dataclasses.replace(d, obj=decisions[j].obj)
            segs[i] = dataclasses.replace(segs[i], obj=decisions[j].obj)
    return type(bound)(tuple(segs), tuple(decisions))
