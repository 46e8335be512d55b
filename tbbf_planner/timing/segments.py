"""From the path's therblig segments to the pieces' knot ranges: boundaries moved to rest points, the
gripper event each segment ends with, and the payload the hand carries."""

from __future__ import annotations

import numpy as np

from tbbf_planner.therbligs import Therblig
from tbbf_planner.trajectory import GripperEvent, JointPath

__all__ = ["GRAVITY", "events_by_segment", "rest_boundaries", "knot_range", "payload_wrench"]

GRAVITY = 9.81


def events_by_segment(path: JointPath) -> dict[int, GripperEvent]:
    """Which segment each gripper event ends: the Grasp (close) or Release (open) segment whose knot
    range holds the event's knot (its last knot or the next segment's first), else the segment holding it."""
    out: dict[int, GripperEvent] = {}
    want = {"close": Therblig.GRASP, "open": Therblig.RELEASE}
    for e in path.events:
        at = int(round(e.at))
        cands = [j for j, s in enumerate(path.segments) if s.start <= at <= s.stop]
        pref = [j for j in cands if path.segments[j].therblig is want[e.action]]
        if pref or cands:
            out[(pref or cands)[0]] = e
    return out


#: m, how much shallower along the hand's approach than at a close's knot a knot before it may be and
#: still take the close (:func:`rest_boundaries`)
CLOSE_DEPTH_TOL = 2e-4


def rest_boundaries(path: JointPath, window: int, kin=None, contact_min: float | None = None) -> dict[int, int]:
    """Move each segment boundary to the slowest knot (in demonstration timing) within ``window``
    knots, so that every piece starts and ends where the demonstrated arm was (nearly) at rest.

    Labelled boundaries come from an annotator or a segmenter and may sit a few frames into a
    motion; a rest-to-rest piece planned from there would have to stop the arm abruptly.

    A boundary at a gripper event (the knot of a close or open event, or the one after it) may not move
    past the event's knot: the event is timed at its piece's end, and moved later it would close or
    open the fingers after the hand has left the object. A boundary at a close moves back only to a knot
    where the hand is at least as deep along its approach (the TCP frame's z axis at the close's knot,
    with ``kin``: a :class:`~tbbf_planner.robot.PandaKinematics`; within :data:`CLOSE_DEPTH_TOL`) as
    at the close's knot; without ``kin`` it does not move back. Closed at a shallower knot, the hand
    would carry the object over the rest of its approach, which the transfer planned with the fingers
    open and without the object (a grasp's last millimetre of descent then presses the held object
    into the table); a labelled close a few frames into the lift that follows a grasp (a demonstration
    replayed) moves back to where the hand was down on the object. An open may move back (the fingers
    open over a placed object). With ``contact_min`` (N), a boundary of a Use does not move into the
    Use's demonstrated contact (:func:`_outside_use_contact`): at the end of a press or a scoop the arm
    barely moves while it pushes, so the slowest knot lies inside the press, and a boundary moved there
    cut the planned force off while it was still rising (spoon tilting's scoop planned at 2.2 N of its
    demonstrated 2.9 N, the rest of the press in the transport after it). Every piece keeps at least one
    knot interval.

    Returns:
        ``{labelled boundary knot: moved knot}`` for the boundaries between segments that have room.
    """
    q, t = path.q, path.t_demo
    n = q.shape[0]
    speed = np.full(n, np.inf)
    if n >= 3:
        dt = np.maximum(t[2:] - t[:-2], 1e-9)
        speed[1:-1] = np.linalg.norm(q[2:] - q[:-2], axis=1) / dt
    out: dict[int, int] = {}
    starts = [s.start for s in path.segments] + [n]
    pinned = {int(round(e.at)) + d: int(round(e.at)) for e in path.events for d in (0, 1)}
    closes = {int(round(e.at)) + d: int(round(e.at)) for e in path.events if e.action == "close" for d in (0, 1)}
    prev = starts[0]
    for j in range(1, len(starts) - 1):
        b = starts[j]
        # never reach the previous (moved) boundary
        lo = max(prev + 1, starts[j - 1] + 1, b - window)
        hi = min(starts[j + 1] - 1, b + window, pinned.get(b, n))
        if lo > hi:
            continue
        cand = np.arange(lo, hi + 1)
        if contact_min is not None:  # a Use's boundary stays outside its demonstrated contact
            cand = cand[_outside_use_contact(path, j, cand, contact_min)]
            if cand.size == 0:
                continue
        if b in closes:
            cand = cand[_close_knots_ok(q, cand, closes[b], kin)]
            if cand.size == 0:
                continue
        out[b] = int(cand[np.argmin(speed[cand])])
        prev = out[b]
    return out


def _outside_use_contact(path: JointPath, j: int, cand: np.ndarray, contact_min: float) -> np.ndarray:
    """``(len(cand),)`` bool: the knots the boundary between segments ``j - 1`` and ``j`` may move to without
    cutting a Use's demonstrated contact (its wrench, less the wrench at the Use's start, at least
    ``contact_min`` N): after the last contact knot of a Use that ends there, before the first of one that
    starts there."""
    from tbbf_planner.therbligs import Therblig

    ok = np.ones(cand.size, dtype=bool)
    W = getattr(path, "wrench_W", None)
    if W is None:
        return ok
    W = np.asarray(W, dtype=float)
    for i, after in ((j - 1, True), (j, False)):
        s = path.segments[i]
        if s.therblig is not Therblig.USE:
            continue
        f = np.linalg.norm(W[s.start:s.stop, :3] - W[s.start, :3], axis=1)
        on = np.flatnonzero(f >= contact_min) + s.start
        if on.size:
            ok &= cand > on[-1] if after else cand < on[0]
    return ok


def _close_knots_ok(q: np.ndarray, cand: np.ndarray, e: int, kin) -> np.ndarray:
    """``(len(cand),)`` bool: the knots ``cand`` a close at knot ``e`` may be moved to (:func:`rest_boundaries`):
    ``e`` and the knots after it, and the knots before it at which the TCP is at least as deep along the
    approach (the TCP frame's z axis at ``e``) as at ``e``, less :data:`CLOSE_DEPTH_TOL` (none without
    ``kin``)."""
    ok = cand >= e
    early = cand[~ok]
    if kin is not None and early.size:
        X = kin.fk_batch(q[np.r_[early, e]])
        depth = (X[:-1, :3, 3] - X[-1, :3, 3]) @ X[-1, :3, 2]
        ok[~ok] = depth >= -CLOSE_DEPTH_TOL
    return ok


def knot_range(path: JointPath, bounds: dict[int, int], i: int) -> tuple[int, int]:
    """The knots ``(a, b)`` (inclusive) the piece of segment ``i`` runs between, with the boundaries
    moved by ``bounds`` (:func:`rest_boundaries`); the last segment runs to the last knot."""
    seg = path.segments[i]
    n = path.n_knots
    a = bounds.get(seg.start, seg.start)
    b = bounds.get(seg.stop, seg.stop) if i + 1 < len(path.segments) else n - 1
    return a, min(b, n - 1)


def payload_wrench(masses: dict[str, float] | None, held: str | None) -> np.ndarray:
    """External wrench ``[f; tau]`` on the hand during a piece: the held payload's weight at the TCP
    (zero where nothing is held or its mass is unknown)."""
    if held is None or not masses or held not in masses:
        return np.zeros(6)
    return np.array([0.0, 0.0, -masses[held] * GRAVITY, 0.0, 0.0, 0.0])
