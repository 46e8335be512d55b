"""Which object each therblig segment acts on, from the demonstration's own motion and scene.

A segmenter (:func:`tbbf_planner.segmentation.segment`) gives therbligs and their frames, not the objects
they act on; a transfer needs both (a Grasp's keyframes are fixed relative to what it grasps). The rule,
on the demonstration scene (objects at their demo poses) and the demonstrated TCP path:

- **Grasp**: the object whose footprint is nearest the TCP (horizontally) at the segment's last frame,
  where the fingers close. It is held until the next Release.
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

import numpy as np

from tbbf_planner.therbligs import Segment, Therblig

__all__ = ["bind_objects"]


def bind_objects(segments, demo, *, under_tol: float = 0.01) -> list[Segment]:
    """``segments`` with ``obj`` set by the rule of the module docstring (objects already set are kept)."""
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.transfer.retarget import _object_box

    scene = demo.scene_obj()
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

    names = list(boxes)
    segs = list(segments)
    obj: list[str | None] = [s.obj for s in segs]
    held: str | None = None
    for i, s in enumerate(segs):
        if s.therblig is Therblig.GRASP:
            if obj[i] is None:
                obj[i] = min(names, key=lambda k: dist(k, s.stop - 1))
            held = obj[i]
        elif s.therblig is Therblig.USE and obj[i] is None:
            others = [k for k in names if k != held] or names
            obj[i] = min(others, key=lambda k: dist(k, (s.start + s.stop) // 2))
        elif s.therblig is Therblig.RELEASE:
            if obj[i] is None:
                under = [k for k in names if k != held and dist(k, s.start) <= under_tol]
                obj[i] = min(under, key=lambda k: dist(k, s.start)) if under else held
            held = None
    contact = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)
    for i, s in enumerate(segs):
        if obj[i] is None and s.therblig in (Therblig.TRANSPORT_EMPTY, Therblig.TRANSPORT_LOADED):
            nxt = next((j for j in range(i + 1, len(segs)) if segs[j].therblig in contact), None)
            obj[i] = obj[nxt] if nxt is not None else None
    return [dataclasses.replace(s, obj=o) for s, o in zip(segs, obj)]
