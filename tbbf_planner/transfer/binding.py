"""Which object each therblig segment acts on: the binding step between segmentation and the problem build.

A segmenter (:func:`tbbf_planner.segmentation.segment`) gives therbligs and their frames, not the objects
they act on; a transfer needs both (a Grasp's keyframes are fixed relative to what it grasps).
:func:`bind_segments` records, per segment, the object and how it was decided (:class:`BindingSource`):
given with the segments (the demonstration's labels, the problem file's list, the caller's code), by the
problem file's ``bindings`` (which override), or by the rule below, with its evidence (the frame it
looked at, the distance).

The rule, on a scene of the demonstration (by default its own: the objects at their demo poses) and the
demonstrated TCP path:

- **Grasp**: the object whose footprint is nearest the TCP (horizontally) at the segment's last frame,
  where the fingers close. It is held until the next Release. A Grasp right after a Release (no transport
  between: the hand has not moved) takes the object just released — a re-grasp in place; the scene's
  poses are the demonstration's start poses and cannot show where that object now lies. A Grasp while
  the hand still holds an object is no sequence one hand can perform: a named error that blames the
  segmentation (field ``segments[i]``).
- **Use**: the object, other than the held one, whose footprint is nearest the TCP at the segment's
  middle frame (the paper a stamp presses, the plate a brush scrubs, the pad a block is flipped on).
- **Release**: the object, other than the held one, under the TCP at the segment's first frame (the
  footprint within ``under_tol``) — the support the held object is set on; none: the held object itself
  (put back where it was taken from).
- **Transport Empty / Loaded**: the object of the next Grasp / Use / Release (the frame the transport
  ends in); none after the last one.
- **Rest / Delay**: none.

The generated demonstrations' labels follow the same convention, and the tests check the rule against
them on every task.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Segment, Therblig

if TYPE_CHECKING:
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.scene import Scene

__all__ = ["BindingSource", "BindingDecision", "Bindings", "bind_segments", "bind_objects", "BINDINGS_FORMAT"]

BINDINGS_FORMAT = "tbbf.bindings"
BINDINGS_VERSION = 1

_CONTACT = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)


class BindingSource(enum.Enum):
    """How a segment's object was decided."""

    LABELS = "labels"  # the demonstration's own labels
    FILE = "file"  # the problem file: its segments list or its ``bindings``
    GIVEN = "given"  # the segments a caller passed in code
    RULE = "rule"  # the binding rule of this module, on the demonstration's motion and scene


@dataclass(frozen=True)
class BindingDecision:
    """Segment ``segment``'s object (None: it acts on none), who decided it and, for the rule, why
    (``evidence``: the rule, the frame it looked at, distances in m)."""

    segment: int
    therblig: Therblig
    obj: str | None
    source: BindingSource
    evidence: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"segment": self.segment, "therblig": self.therblig.code, "object": self.obj,
                "source": self.source.value, "evidence": dict(self.evidence)}


@dataclass(frozen=True)
class Bindings:
    """The binding step's result: the segments with their objects set, and one decision per segment."""

    segments: tuple[Segment, ...]
    decisions: tuple[BindingDecision, ...]

    def to_dict(self) -> dict[str, Any]:
        """The ``bindings.json`` artefact."""
        return {"format": BINDINGS_FORMAT, "version": BINDINGS_VERSION,
                "bindings": [d.to_dict() for d in self.decisions]}


def _distances(demo, scene) -> tuple[list[str], Any]:
    """The scene's object names and ``dist(name, frame)``: the signed horizontal distance (m) from the
    demonstrated TCP at ``frame`` to the object's footprint."""
    from tbbf_planner.transfer.retarget import _object_box

    if scene is None or not scene.objects:
        raise ValidationError("the demonstration has no scene objects to bind segments to", field="segments",
                              expected="a demonstration with scene_json")
    boxes = {o.name: _object_box(o.spec, np.asarray(o.X_WO)) for o in scene.objects}
    p = np.asarray(demo.p_WE)
    n = p.shape[0]

    def dist(name: str, frame: int) -> float:
        ob = boxes[name]
        q = np.r_[p[min(max(frame, 0), n - 1), :2], ob.height][None]
        return float(ob.signed_distance(q)[0])

    return list(boxes), dist


def _nearest(names: Sequence[str], dist, frame: int) -> tuple[str, dict[str, Any]]:
    """The name nearest at ``frame`` and its evidence (its distance and the runner-up's)."""
    d = {k: dist(k, frame) for k in names}
    order = sorted(names, key=lambda k: d[k])
    ev: dict[str, Any] = {"frame": int(frame), "distance": round(d[order[0]], 6)}
    if len(order) > 1:
        ev["runner_up"] = {"object": order[1], "distance": round(d[order[1]], 6)}
    return order[0], ev


def _rule(segments: Sequence[Segment], demo, scene, under_tol: float
          ) -> list[tuple[str | None, dict[str, Any] | None]]:
    """Per segment, ``(object, evidence)`` by the rule of the module docstring; evidence None where the
    segment's object was already set (it is kept)."""
    names, dist = _distances(demo, scene)
    segs = list(segments)
    out: list[tuple[str | None, dict[str, Any] | None]] = [(s.obj, None) for s in segs]
    held: str | None = None
    released: tuple[int, str | None] | None = None  # (segment, object) of the last Release
    for i, s in enumerate(segs):
        if s.therblig is Therblig.GRASP:
            if held is not None:
                raise ValidationError(
                    f"segment {i}: a Grasp at frames {s.start}-{s.stop} while the hand holds {held!r} (no Release "
                    "since its Grasp): the segmentation is not a sequence one hand can perform",
                    field=f"segments[{i}]", therblig=s.therblig.code, frame=int(s.start),
                    expected="a Release before the next Grasp (check the segmentation)")
            if s.obj is None and released is not None and released[0] == i - 1 and released[1] is not None:
                out[i] = (released[1], {"rule": "the object just released, where the hand still is (a re-grasp "
                                                "in place)", "release_segment": released[0]})
            elif s.obj is None:
                obj, ev = _nearest(names, dist, s.stop - 1)
                out[i] = (obj, {"rule": "the footprint nearest the TCP where the fingers close", **ev})
            held = out[i][0]
        elif s.therblig is Therblig.USE and s.obj is None:
            others = [k for k in names if k != held] or names
            obj, ev = _nearest(others, dist, (s.start + s.stop) // 2)
            out[i] = (obj, {"rule": "the footprint nearest the TCP mid-use, other than the held object",
                            "held": held, **ev})
        elif s.therblig is Therblig.RELEASE:
            if s.obj is None:
                under = {k: dist(k, s.start) for k in names if k != held and dist(k, s.start) <= under_tol}
                if under:
                    obj = min(under, key=under.get)
                    out[i] = (obj, {"rule": "the support under the TCP where the release starts",
                                    "frame": int(s.start), "distance": round(under[obj], 6),
                                    "under_tol": under_tol, "held": held})
                else:
                    out[i] = (held, {"rule": "the held object, put back (no support under the TCP)",
                                     "frame": int(s.start), "under_tol": under_tol, "held": held})
            released, held = (i, held), None
    for i, s in enumerate(segs):
        if s.obj is not None:
            continue
        if s.therblig in (Therblig.TRANSPORT_EMPTY, Therblig.TRANSPORT_LOADED):
            nxt = next((j for j in range(i + 1, len(segs)) if segs[j].therblig in _CONTACT), None)
            out[i] = ((out[nxt][0], {"rule": "the object of the next contact segment", "segment": nxt})
                      if nxt is not None else (None, {"rule": "no contact segment follows"}))
        elif s.therblig in (Therblig.REST, Therblig.DELAY):
            out[i] = (None, {"rule": "rest and delay act on no object"})
    return out


def bind_objects(segments: Sequence[Segment], demo: Demonstration, *, scene: Scene | None = None, under_tol: float = 0.01) -> list[Segment]:
    """``segments`` with ``obj`` set by the rule of the module docstring (objects already set are kept), on
    ``scene`` (default: the demonstration's own)."""
    scene = demo.scene_obj() if scene is None else scene
    return [dataclasses.replace(s, obj=o) for s, (o, _) in zip(segments, _rule(segments, demo, scene, under_tol))]


def bind_segments(segments: Sequence[Segment], demo: Demonstration, *, origin: BindingSource, use_rule: bool = False,
                  overrides: Mapping[int, str | None] | None = None,
                  overrides_source: BindingSource = BindingSource.FILE, scene: Scene | None = None,
                  file: str | Path | None = None, under_tol: float = 0.01) -> Bindings:
    """Bind each segment to the object it acts on.

    Args:
        segments: the segmentation step's segments (their ``obj``, where set, was decided by ``origin``).
        demo: the :class:`~tbbf_planner.demo.Demonstration` (its TCP path, and its scene by default).
        origin: who set the objects the segments carry.
        use_rule: run the rule of the module docstring for the segments without an object (the
            segmenter's, which carry none); otherwise those stay unbound.
        overrides: segment index -> object (None: no object), e.g. a problem file's ``bindings``; applied
            last, after the rule, recorded as ``overrides_source``.
        scene: the :class:`~tbbf_planner.scene.Scene` the rule and the object names are read from
            (default: the demonstration's).
        file: the problem file, for messages.

    Raises:
        ValidationError: no scene; an override's index out of range or its object unknown
            (field ``bindings.K``).
    """
    segs = list(segments)
    if use_rule:
        bound = _rule(segs, demo, demo.scene_obj() if scene is None else scene, under_tol)
    else:
        bound = [(s.obj, None) for s in segs]
    decisions = [BindingDecision(i, s.therblig, o, origin if ev is None else BindingSource.RULE, ev or {})
                 for i, (s, (o, ev)) in enumerate(zip(segs, bound))]
    scene = demo.scene_obj() if scene is None else scene
    if scene is None:
        raise ValidationError("the demonstration has no scene", file=file, field="demo",
                              expected="a demonstration with scene_json (object poses)")
    names = [o.name for o in scene.objects]
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ValidationError(f"got {overrides!r}", file=file, field="bindings",
                              expected="a mapping segment index -> object")
    for k, obj in (overrides or {}).items():
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(segs):
            raise ValidationError(f"segment index {k!r}", file=file, field=f"bindings.{k}",
                                  expected=f"an integer 0..{len(segs) - 1}")
        if obj is not None and obj not in names:
            raise ValidationError(f"unknown object {obj!r}", file=file, field=f"bindings.{k}",
                                  expected="one of " + ", ".join(names))
        decisions[k] = BindingDecision(k, segs[k].therblig, obj, overrides_source)
    return Bindings(tuple(dataclasses.replace(s, obj=d.obj) for s, d in zip(segs, decisions)), tuple(decisions))
