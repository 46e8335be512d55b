"""Object-relative retargeting: from a problem to the knots, reference poses, keyframes, obstacles and
wrenches the constraint families and back-ends work on (pure numpy; no solver here).

For a segment bound to object O the demonstrated TCP pose relative to O is kept::

    X_WE_new(t) = T_O · X_WE_demo(t),    T_O = X_WO_new · X_WO_demo⁻¹.

Each segment has a *frame* (the object whose T applies): Grasp / Use / Release their object; Transport its
destination (None = home, the identity); Rest / Delay the frame the previous segment ended in (identity at
the start). A Transport's reference blends T from the frame it starts in to its destination's with a
smoothstep in demonstration time, so its shape follows the demonstration at both ends.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from tbbf_planner.geometry import pose_inv
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.transfer.symmetry import rz, symmetric_frame

if TYPE_CHECKING:
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["CONTACT", "HOLD", "TRANSPORT", "Obstacle", "Plan", "build_plan", "frame_transform", "rolled_grasps"]

CONTACT = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)
#: the retreat knots after a Release (see build_plan) lie within this many frames (0.1 s each) of the
#: transport's start
RETREAT_FRAMES = 20
HOLD = (Therblig.REST, Therblig.DELAY)
TRANSPORT = (Therblig.TRANSPORT_EMPTY, Therblig.TRANSPORT_LOADED)


@dataclass(frozen=True)
class Obstacle:
    """An object as a vertical, flat-topped prism from the table to ``height`` m over a rounded rectangle:
    centre ``xy (2,)`` m, half-sides ``half (2,)`` m along the heading ``yaw`` rad, corners rounded with
    radius ``corner`` m (``corner <= min(half)``). A cylinder is ``half = (r, r)``, ``corner = r``; a box
    is ``corner = 0``. :func:`_object_box` takes whichever of the two bounds the object's footprint with
    less area."""

    name: str
    xy: np.ndarray
    half: np.ndarray
    yaw: float
    corner: float
    height: float

    @property
    def radius(self) -> float:
        """m, the radius of the circle about ``xy`` that holds the footprint."""
        hx, hy = float(self.half[0]) - self.corner, float(self.half[1]) - self.corner
        return math.hypot(hx, hy) + self.corner

    def signed_distance(self, P: np.ndarray) -> np.ndarray:
        """m, signed distance of points ``P (M, 3)`` to the prism (negative inside): the reference the
        clearance rows are tested against (closest point by clamping, not the rows' formula)."""
        P = np.atleast_2d(np.asarray(P, float))
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = P[:, :2] - np.asarray(self.xy)
        uv = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        inner = np.asarray(self.half, float) - self.corner
        near = np.clip(uv, -inner, inner)
        a = np.linalg.norm(uv - near, axis=1) - self.corner  # signed, outside the rectangle's core
        inside_core = np.all(np.abs(uv) <= inner, axis=1)
        a = np.where(inside_core, np.max(np.abs(uv) - inner, axis=1) - self.corner, a)
        b = P[:, 2] - self.height
        out = np.hypot(np.maximum(a, 0.0), np.maximum(b, 0.0))
        return np.where(np.maximum(a, b) > 0, out, np.maximum(a, b))


@dataclass(frozen=True, eq=False)
class Plan:
    """What retargeting fixes before optimisation.

    Attributes:
        frames: ``(N,)`` demonstration frame index of each knot (strictly increasing).
        t: ``(N,)`` s, demonstration time of each knot.
        seg: ``(N,)`` segment index per knot; segments: the problem's segments (demo frames).
        knot_segments: the segments with ``start/stop`` in knot indices.
        X_ref: ``(N, 4, 4)`` retargeted TCP poses; X_demo: ``(N, 4, 4)`` demonstrated ones.
        T: ``(N, 4, 4)`` the transform applied at each knot.
        keyframes: knot indices of hard keyframes; path: knot indices under path tolerance (contact
            segments, keyframes excluded); free: knots with a shape-keeping cost only.
        hold_pairs: ``(M, 2)`` knot pairs that must be equal (Rest / Delay).
        obstacles: per knot, the objects it must keep clear of.
        held: per knot, ``(P, 4)`` held-object spheres ``[p_ES (3), r]`` in the TCP frame (P may be 0).
        held_vs_table: ``(N,)`` bool, whether the held object must clear the table at this knot.
        hand_vs_table: ``(N,)`` bool, whether the hand spheres must clear the table (not in contact
            segments).
        wrench_W: ``(N, 6)`` the demonstrated wrench on the hand, moved with T and clamped to force_max.
        events: ``(knot, action, object)`` gripper events.
        q_demo: ``(N, 7)`` rad, the demonstration's joints at the knots.
    """

    frames: np.ndarray
    t: np.ndarray
    seg: np.ndarray
    segments: tuple[Segment, ...]
    knot_segments: tuple[Segment, ...]
    X_ref: np.ndarray
    X_demo: np.ndarray
    T: np.ndarray
    keyframes: np.ndarray
    path: np.ndarray
    free: np.ndarray
    hold_pairs: np.ndarray
    obstacles: tuple[tuple[Obstacle, ...], ...]
    held: tuple[np.ndarray, ...]
    held_vs_table: np.ndarray
    hand_vs_table: np.ndarray
    wrench_W: np.ndarray
    events: tuple[tuple[int, str, str], ...]
    q_demo: np.ndarray
    #: ``(R, 2)`` int: pairs (knot, knot of the Release it follows) of the transports' first knots after a
    #: Release, where the hand must leave the placed object upwards (the Retreat family)
    retreat: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    #: object -> rad, the turn about the object's own z axis (a symmetry of its shape) applied to its new
    #: pose before retargeting (0 where none was needed)
    symmetry_turn: dict = field(default_factory=dict)
    #: object -> rad, the turn of its grasp about the fingers' closing axis (:func:`rolled_grasps`; 0
    #: where the demonstrated grasp is kept)
    grasp_roll: dict = field(default_factory=dict)
    #: ``(T, 3)`` int: knots ``(a, m, b)`` added by the transfer's knot refinement, knot ``m`` on the chord
    #: ``(q_a + q_b) / 2`` of the interval it splits (the RefinedKnot family)
    ties: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), int))
    #: ``(N, 3)`` m, the TCP positions the shape-keeping cost pulls the knots to: the reference's, except
    #: at the contact path knots, where it is the demonstration low-passed within its segment
    #: (:data:`PATH_SMOOTHING_S`) then retargeted (``None``: ``X_ref``'s positions)
    p_track: np.ndarray | None = None
    #: ``(frame, sphere, against) -> m``: clearance rows whose lower bound the knot refinement raised at the
    #: knot of that demonstration frame (``against``: an obstacle's name, or ``"table"``), where the chord
    #: between two adjacent-frame knots comes closer to it than the knots do and no knot fits between
    #: them (:func:`~tbbf_planner.transfer.refine.refine_knots`)
    lifts: dict = field(default_factory=dict)
    #: per knot, the object a Use acts on with a held tool, or None (see :func:`_scene_at_knots`): it is
    #: among that knot's obstacles, for the arm's spheres and the tool's, each row with a floor at what the
    #: retargeted reference itself does to it (the clearance families); ``()``: None at every knot
    use_target: tuple = ()
    #: (m, rad), the path tolerances of the contact knots (:class:`~tbbf_planner.transfer.problem.Tolerances`):
    #: how far a tool sphere may move from where the reference puts it, which the clearance floors of the
    #: tool against its Use's target and the table allow beyond the reference
    path_tol: tuple = (0.0, 0.0)

    @property
    def n(self) -> int:
        return int(self.frames.size)


def frame_transform(X_WO_new: np.ndarray, X_WO_demo: np.ndarray) -> np.ndarray:
    """``T_O = X_WO_new · X_WO_demo⁻¹`` (4, 4)."""
    return X_WO_new @ pose_inv(X_WO_demo)


def _blend(TA: np.ndarray, TB: np.ndarray, s: float) -> np.ndarray:
    """Planar blend of two transforms (yaw about z and translation), smoothstep in ``s``."""
    s = 3 * s * s - 2 * s ** 3
    ya, yb = math.atan2(TA[1, 0], TA[0, 0]), math.atan2(TB[1, 0], TB[0, 0])
    dy = (yb - ya + math.pi) % (2 * math.pi) - math.pi
    y = ya + s * dy
    out = np.eye(4)
    c, si = math.cos(y), math.sin(y)
    out[:2, :2] = [[c, -si], [si, c]]
    out[:3, 3] = (1 - s) * TA[:3, 3] + s * TB[:3, 3]
    # keep any non-planar part (tilt) of TB exactly at s = 1 and of TA at s = 0
    if s >= 1.0:
        return TB.copy()
    if s <= 0.0:
        return TA.copy()
    return out


def _segment_frames(segs) -> list[tuple[str | None, str | None]]:
    """(start frame object, end frame object) per segment."""
    out = []
    prev_end: str | None = None
    for s in segs:
        if s.therblig in CONTACT:
            start = end = s.obj
        elif s.therblig in TRANSPORT:
            start, end = prev_end, s.obj
        else:
            start = end = prev_end
        out.append((start, end))
        prev_end = end
    return out


def _object_box(spec, X_WO: np.ndarray) -> Obstacle:
    """The object's :class:`Obstacle`: the footprint of its bounding points at ``X_WO`` bounded by the
    smaller (in area) of the minimum-area rectangle (a box, a book: its own rectangle) and the circle
    about the footprint's centre (a can, a bowl): a circle alone would make a long box a disc far larger
    than its footprint."""
    pts = spec.hull_points_O() @ X_WO[:3, :3].T + X_WO[:3, 3]
    xy = pts[:, :2]
    top = float(pts[:, 2].max())
    lo, hi = xy.min(0), xy.max(0)
    c = 0.5 * (lo + hi)
    r = float(np.linalg.norm(xy - c, axis=1).max())
    circle = Obstacle(spec.name, c, np.array([r, r]), 0.0, r, top)
    try:
        P = xy[ConvexHull(xy).vertices]
    except Exception:  # noqa: BLE001 - a degenerate footprint: the circle bounds it
        return circle
    best = None
    for e in np.diff(np.vstack([P, P[:1]]), axis=0):
        yaw = math.atan2(e[1], e[0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        u, v = P @ np.array([cy, sy]), P @ np.array([-sy, cy])
        area = float((u.max() - u.min()) * (v.max() - v.min()))
        if best is None or area < best[0]:
            um, vm = 0.5 * (u.max() + u.min()), 0.5 * (v.max() + v.min())
            best = (area, yaw, np.array([um * cy - vm * sy, um * sy + vm * cy]),
                    0.5 * np.array([u.max() - u.min(), v.max() - v.min()]))
    if best is None or best[0] >= math.pi * r * r:
        return circle
    return Obstacle(spec.name, best[2], best[3], best[1], 0.0, top)


def object_prisms(spec, X_WO: np.ndarray) -> tuple[Obstacle, ...]:
    """The :class:`Obstacle` prisms that stand for an object at ``X_WO`` in the clearance rows: one
    (:func:`_object_box`) for a box or a cylinder; for a composite, one per part, each from the table to
    that part's top (a pen holder's low tray and its tall pens, not one block of the tray's footprint as tall
    as the tallest pen). The parts' prisms hold every part, so they hold the object; a part resting on
    another reaches down to the table, which only widens what the arm keeps clear of."""
    if spec.shape != "composite" or len(spec.parts) < 2:
        return (_object_box(spec, X_WO),)
    return tuple(_object_box(_PartHull(spec.name, p), X_WO) for p in spec.parts)


@dataclass(frozen=True)
class _PartHull:
    """One part of a composite, read as an object by :func:`_object_box` (its name and bounding points)."""

    name: str
    part: Any

    def hull_points_O(self) -> np.ndarray:
        return self.part.hull_points_O()


def _held_spheres(spec, X_EO: np.ndarray) -> np.ndarray:
    """Spheres ``(P, 4)`` [p_ES, r] that cover the held object's bounding box, along its longest axis.

    The box (length L along that axis, cross-section half-diagonal ρ) is cut into P = ceil(L / ρ) equal
    cells; each cell's sphere sits at its centre with the radius of the cell's farthest corner,
    sqrt((L / 2P)² + ρ²) ≤ 1.12 ρ, so every point of the box is inside a sphere (spheres of radius ρ
    with their centres ρ inside the ends would leave each end face's rim up to 0.22 ρ outside)."""
    pts = spec.hull_points_O()
    lo, hi = pts.min(0), pts.max(0)
    ext = hi - lo
    ax = int(np.argmax(ext))
    others = [i for i in range(3) if i != ax]
    rho = 0.5 * float(np.linalg.norm(ext[others]))
    n = max(1, int(math.ceil(ext[ax] / max(rho, 1e-3))))
    cell = ext[ax] / n
    r = math.sqrt((0.5 * cell) ** 2 + rho ** 2)
    centre = 0.5 * (lo + hi)
    out = []
    for i in range(n):
        p_O = centre.copy()
        p_O[ax] = lo[ax] + (i + 0.5) * cell
        out.append(np.r_[X_EO[:3, :3] @ p_O + X_EO[:3, 3], r])
    return np.array(out)


def _contact_frame(demo, s: Segment) -> int:
    """The frame of a Grasp / Release where the hand is lowest (the grasp / place pose)."""
    z = demo.p_WE[s.start:s.stop, 2]
    return int(s.start + int(np.argmin(z)))


#: s, the standard deviation of the Gaussian that low-passes the demonstrated TCP path of each Grasp /
#: Use / Release before its path knots (every ``contact_stride``-th frame) are pulled to it: the hand's
#: tremor and sensor noise at 10 Hz, sampled at the knots, is no shape to keep; a press's 1-s descent is
#: kept
PATH_SMOOTHING_S = 0.15


def _smoothed_path(Xd: np.ndarray, segs, dt: float) -> np.ndarray:
    """``(F, 3)`` the TCP positions of ``Xd (F, 4, 4)``, each Grasp / Use / Release segment low-passed on its
    own (zero-phase Gaussian of :data:`PATH_SMOOTHING_S`, its ends held)."""
    P = np.array(Xd[:, :3, 3], dtype=float, copy=True)
    sigma = PATH_SMOOTHING_S / max(float(dt), 1e-9)
    for s in segs:
        if s.therblig in CONTACT and s.stop - s.start >= 3:
            P[s.start:s.stop] = gaussian_filter1d(Xd[s.start:s.stop, :3, 3], sigma, axis=0, mode="nearest")
    return P


#: The Panda hand closes its fingers along the TCP frame's y axis: a parallel grasp turned about that axis
#: (through the TCP) keeps its contacts on the same two faces of the object.
FINGER_AXIS_E = np.array([0.0, 1.0, 0.0])


def _line_rotation(X_c: np.ndarray, angle: float) -> np.ndarray:
    """The rigid motion (4, 4) turning by ``angle`` about the finger axis of the hand pose ``X_c`` (the line
    through its TCP along its y axis): ``X_c · R_y(angle) · X_c⁻¹``."""
    R = np.eye(4)
    R[:3, :3] = Rotation.from_rotvec(float(angle) * FINGER_AXIS_E).as_matrix()
    return X_c @ R @ pose_inv(X_c)


def _ramp(M: np.ndarray, X_c: np.ndarray, angle: float, seg, rising: bool) -> None:
    """``M[f]`` over the frames of ``seg``: the turn about ``X_c``'s finger axis by ``angle`` times a
    smoothstep from 0 to 1 (``rising``) or from 1 to 0."""
    t0, t1 = seg.start, seg.stop
    for f in range(t0, t1):
        u = (f - t0) / max(t1 - 1 - t0, 1)
        w = 3 * u * u - 2 * u ** 3
        M[f] = _line_rotation(X_c, angle * (w if rising else 1.0 - w))


def rolled_grasps(Xd: np.ndarray, demo, segs, rolls: dict) -> np.ndarray:
    """The demonstration's hand poses ``Xd (F, 4, 4)`` with the grasps of ``rolls`` (object -> rad) turned
    about the fingers' closing axis (:data:`FINGER_AXIS_E`), a copy.

    The object's own motion is kept: while it is held (from the Grasp's contact frame to the Release's)
    each hand pose turns about its own finger axis, ``X(t) · R_y(a)``, so the object's pose ``X(t) X_EO`` -
    and with it every object-relative keyframe and path of the Use and Release - is the demonstrated
    one; before the grasp and after the release the hand turns rigidly about the finger axis of the grasp
    (place) pose, so the approach and the retreat keep their lines relative to the object. The turn ramps
    in (smoothstep) over the last Transport before the Grasp and out over the first one after the Release.
    A parallel-jaw grasp turned so still holds the object between the same faces; a hand leaning over a
    block's edge can lean less (or more), away from a box beside it."""
    out = np.array(Xd, dtype=float, copy=True)
    F = out.shape[0]
    for i, s in enumerate(segs):
        a = float(rolls.get(s.obj, 0.0)) if s.therblig is Therblig.GRASP else 0.0
        if a == 0.0:
            continue
        c1 = _contact_frame(demo, s)
        j = next((j for j in range(i + 1, len(segs)) if segs[j].therblig is Therblig.RELEASE), None)
        c2 = _contact_frame(demo, segs[j]) if j is not None else F
        before = next((k for k in range(i - 1, -1, -1) if segs[k].therblig in TRANSPORT), None)
        after = next((k for k in range(j + 1, len(segs)) if segs[k].therblig in TRANSPORT), None) \
            if j is not None else None
        M = np.tile(np.eye(4), (F, 1, 1))
        f0 = segs[before].start if before is not None else 0
        if before is not None:  # ramp in
            _ramp(M, Xd[c1], a, segs[before], rising=True)
            f0 = segs[before].stop
        G1 = _line_rotation(Xd[c1], a)
        M[f0:c1] = G1
        for f in range(c1, min(c2 + 1, F)):
            M[f] = _line_rotation(Xd[f], a)
        if c2 < F:
            G2 = _line_rotation(Xd[c2], a)
            f1 = segs[after].start if after is not None else F
            M[c2 + 1:f1] = G2
            if after is not None:  # ramp out
                _ramp(M, Xd[c2], a, segs[after], rising=False)
        out = M @ out
    return out


#: N, the prominence of a contact-force peak of a Use segment that becomes a knot (a press's peak lasts a
#: few demonstration frames: a knot every contact_stride-th frame would miss it, and with it the force)
PEAK_PROMINENCE = 2.0


def _contact_peaks(demo, s: Segment) -> list[int]:
    """The frames of a Use segment at which the contact force (the wrist force minus its value at the
    segment's start) peaks by at least :data:`PEAK_PROMINENCE` N."""
    f = np.asarray(demo.wrench_E[s.start:s.stop, :3], dtype=float)
    if f.shape[0] < 3:
        return []
    mag = np.linalg.norm(f - f[0], axis=1)
    peaks, _ = find_peaks(mag, prominence=PEAK_PROMINENCE)
    return [int(s.start + p) for p in peaks]


def build_plan(problem: TransferProblem, turns: Mapping[str, float] | None = None,
               refine: Sequence[Sequence[int]] = (), rolls: Mapping[str, float] | None = None) -> Plan:
    """Knots, references and per-knot geometry of ``problem`` (a :class:`TransferProblem`).

    ``turns``: object -> rad, a symmetry turn to use instead of :func:`symmetric_frame`'s choice (it must
    be a multiple of the object's :func:`yaw_symmetry`). ``refine``: demonstration-frame triplets
    ``(a, m, b)``: frame ``m`` becomes a knot tied to the chord of the knots at frames ``a`` and ``b``
    (:attr:`Plan.ties`; the transfer's knot refinement adds them where a path cuts an object between two
    knots). ``rolls``: object -> rad, its grasp turned about the fingers' closing axis
    (:func:`rolled_grasps`)."""
    demo = problem.demo
    segs = problem.segments
    rolls = {k: float(v) for k, v in (rolls or {}).items() if float(v) != 0.0}
    Xd_all, R_demo_all = _demo_poses(demo, segs, rolls)
    specs = {o.name: o.spec for o in problem.scene.objects}
    # retarget each object through its symmetric equivalent nearest the demonstrated heading
    sym = {k: symmetric_frame(specs.get(k), problem.X_WO_new[k], problem.X_WO_demo[k]) for k in problem.X_WO_demo}
    for k, a in (turns or {}).items():
        sym[k] = (np.asarray(problem.X_WO_new[k], float) @ rz(float(a)), float(a))
    T_obj = {k: frame_transform(sym[k][0], problem.X_WO_demo[k]) for k in problem.X_WO_demo}

    def T_of(name):
        return np.eye(4) if name is None else T_obj[name]

    knots = _knot_frames(problem, Xd_all, refine)
    frames_a, seg_idx = knots.frames, knots.seg
    T = _knot_transforms(segs, frames_a, seg_idx, T_of)
    X_demo = Xd_all[frames_a]
    X_ref = T @ X_demo
    p_smooth = _smoothed_path(Xd_all, segs, float(demo.dt))[frames_a]
    keyframes = np.array([k for k, f in enumerate(frames_a) if f in knots.key_frames], dtype=int)
    # per retreat knot, the knot of the Release it leaves (that segment's last knot)
    rset = set(knots.retreat_frames)
    retreat = np.array([(k, knots.segments[seg_idx[k] - 1].stop - 1) for k, f in enumerate(frames_a) if f in rset],
                       dtype=int).reshape(-1, 2)
    contact = np.isin(seg_idx, [i for i, s in enumerate(segs) if s.therblig in CONTACT])
    path = np.array([k for k in np.flatnonzero(contact) if k not in set(keyframes)], dtype=int)
    free = np.flatnonzero(~contact)
    p_track = X_ref[:, :3, 3].copy()
    p_track[path] = np.einsum("nij,nj->ni", T[path, :3, :3], p_smooth[path]) + T[path, :3, 3]
    hold = []
    for i, s in enumerate(segs):
        if s.therblig in HOLD:
            ks = np.flatnonzero(seg_idx == i)
            hold += [(int(a), int(b)) for a, b in zip(ks[:-1], ks[1:])]
    hold_pairs = np.array(hold, dtype=int).reshape(-1, 2)
    scene = _scene_at_knots(problem, specs, seg_idx, Xd_all, T_of)
    wrench = _knot_wrenches(problem, frames_a, R_demo_all, T)
    return Plan(frames=frames_a, t=demo.t[frames_a] - demo.t[0], seg=seg_idx, segments=tuple(segs),
                knot_segments=knots.segments, X_ref=X_ref, X_demo=X_demo, T=T, keyframes=keyframes,
                path=path, free=free, hold_pairs=hold_pairs, obstacles=scene.obstacles, held=scene.held,
                held_vs_table=scene.held_vs_table, hand_vs_table=scene.hand_vs_table, wrench_W=wrench,
                events=scene.events, retreat=retreat, q_demo=demo.q[frames_a], use_target=scene.use_target,
                path_tol=(float(problem.tolerances.path_position), float(problem.tolerances.path_rotation)),
                symmetry_turn={k: v[1] for k, v in sym.items() if v[1] != 0.0}, ties=knots.ties, grasp_roll=rolls,
                p_track=p_track)


def _demo_poses(demo: Demonstration, segs, rolls: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """``(Xd (F, 4, 4), R_demo (F, 3, 3))``: the demonstrated TCP poses (with the grasps of ``rolls``
    turned, :func:`rolled_grasps`) and the demonstrated hand orientations (the wrench's frame: a turned
    grasp keeps it in W)."""
    Xd_all = np.tile(np.eye(4), (demo.n_frames, 1, 1))
    Xd_all[:, :3, 3] = demo.p_WE
    Xd_all[:, :3, :3] = Rotation.from_rotvec(demo.rvec_WE).as_matrix()
    R_demo_all = Xd_all[:, :3, :3].copy()
    if rolls:
        Xd_all = rolled_grasps(Xd_all, demo, segs, rolls)
    return Xd_all, R_demo_all


@dataclass(frozen=True)
class _Knots:
    """The knots :func:`_knot_frames` chooses: demonstration ``frames (N,)``, segment ``seg (N,)`` of each,
    the ``segments`` in knot indices, the ``key_frames`` and ``retreat_frames`` (demonstration frames) and
    the refinement ``ties (T, 3)`` (knot indices)."""

    frames: np.ndarray
    seg: np.ndarray
    segments: tuple[Segment, ...]
    key_frames: set[int]
    retreat_frames: list[int]
    ties: np.ndarray


def _knot_frames(problem: TransferProblem, Xd_all: np.ndarray, refine) -> _Knots:
    """The demonstration frames that become knots: every ``stride``-th frame of a segment
    (``contact_stride`` in contact), its last frame, the contact frames of Grasp / Release, the contact
    force peaks of a Use, the retreat frames after a Release and the refinement's frames."""
    demo, segs, kc = problem.demo, problem.segments, problem.knots
    frames: list[int] = []
    key_frames: set[int] = set()
    retreat_frames: list[int] = []
    for i_s, s in enumerate(segs):
        stride = kc.contact_stride if s.therblig in CONTACT else kc.stride
        fr = list(range(s.start, s.stop, stride))
        if s.therblig in TRANSPORT and i_s > 0 and segs[i_s - 1].therblig is Therblig.RELEASE:
            # the hand leaves a placed object: the first frames at which the demonstrated hand has risen
            # half and one and a half retreat heights become knots, so that the retreat (see
            # Plan.retreat) is checked while the fingers are still around the object and once clear of
            # it; every knot of the transport up to the last of them is a retreat knot (a free stride
            # knot in between could bend the path sideways while the fingers are still around the object)
            h = problem.limits.retreat_height
            rise = Xd_all[s.start:min(s.start + RETREAT_FRAMES, s.stop), 2, 3] - Xd_all[s.start, 2, 3]
            r = sorted({s.start + int(np.argmax(rise >= c * h)) for c in (0.5, 1.5) if h > 0.0 and (rise >= c * h).any()})
            fr.extend(r)
            if r:
                retreat_frames.extend(f for f in fr if s.start <= f <= r[-1])
        if s.therblig in HOLD:
            fr = sorted({s.start, s.stop - 1} | set(range(s.start, s.stop, max(stride, 10))))
        fr.append(s.stop - 1)
        if s.therblig in (Therblig.GRASP, Therblig.RELEASE):
            c = _contact_frame(demo, s)
            fr.append(c)
            key_frames |= {s.start, c, s.stop - 1}
        elif s.therblig is Therblig.USE:
            key_frames |= {s.start, s.stop - 1}
            fr.extend(_contact_peaks(demo, s))
        frames.extend(fr)
    refine = [tuple(int(f) for f in r) for r in refine]
    frames.extend(m for _, m, _ in refine)
    frames_a = np.array(sorted(set(frames)))
    knot_of = {int(f): k for k, f in enumerate(frames_a)}
    missing = [r for r in refine if any(f not in knot_of for f in r)]
    if missing:
        raise ValueError(f"refinement triplets {missing[:3]} name frames that are not knots")
    ties = np.array([[knot_of[f] for f in r] for r in refine], dtype=int).reshape(-1, 3)
    seg_idx = np.searchsorted([s.start for s in segs], frames_a, side="right") - 1
    knot_segments = []
    for i, s in enumerate(segs):
        ks = np.flatnonzero(seg_idx == i)
        knot_segments.append(Segment(s.therblig, int(ks[0]), int(ks[-1]) + 1, s.obj))
    return _Knots(frames_a, seg_idx, tuple(knot_segments), key_frames, retreat_frames, ties)


def _knot_transforms(segs, frames_a: np.ndarray, seg_idx: np.ndarray, T_of) -> np.ndarray:
    """``(N, 4, 4)``, the transform applied at each knot: its segment's frame's, blended along a
    Transport from the frame it starts in to its destination's (:func:`_blend`)."""
    ends = _segment_frames(segs)
    T = np.empty((frames_a.size, 4, 4))
    for k, (f, i) in enumerate(zip(frames_a, seg_idx)):
        s = segs[i]
        a, b = ends[i]
        if s.therblig in TRANSPORT:
            u = (f - s.start) / max(s.stop - 1 - s.start, 1)
            T[k] = _blend(T_of(a), T_of(b), float(u))
        else:
            T[k] = T_of(b)
    return T


@dataclass(frozen=True)
class _KnotScene:
    """Per knot, what :func:`_scene_at_knots` finds: the obstacles, the held object's spheres, whether
    the held object and the hand must clear the table, the target of a Use with a held tool (or None);
    and the gripper events."""

    obstacles: tuple[tuple[Obstacle, ...], ...]
    held: tuple[np.ndarray, ...]
    held_vs_table: np.ndarray
    hand_vs_table: np.ndarray
    events: tuple[tuple[int, str, str], ...]
    use_target: tuple[str | None, ...]


def _scene_at_knots(problem: TransferProblem, specs: dict, seg_idx: np.ndarray, Xd_all: np.ndarray,
                    T_of) -> _KnotScene:
    """The objects each knot must keep clear of (where they are then: a released object stays where it
    was placed), the object held at it and the gripper events (:class:`_KnotScene`).

    A Grasp or Release acts on its object with the fingers, and a Use with an empty hand with the hand
    itself: that object is no obstacle there. A Use with a held tool acts on its target with the tool
    only: the target stays an obstacle of that Use's knots (``use_target``), and the clearance families
    bound every sphere rigid with the hand against it no deeper than the retargeted reference goes (the
    demonstration's own contact, object-relative), the hand's and fingers' spheres at most to touching,
    the arm's other spheres by the clearance."""
    demo, segs = problem.demo, problem.segments
    ends = _segment_frames(segs)
    n = seg_idx.size
    obstacles, held, held_tab, hand_tab = [], [], np.zeros(n, bool), np.zeros(n, bool)
    events, target = [], []
    # object poses change when a held object is released
    poses = {k: np.asarray(v, dtype=float) for k, v in problem.X_WO_new.items()}
    boxes: dict = {}  # (name, pose bytes) -> Obstacle: most segments see the same objects where they were

    def box_of(nm: str) -> tuple[Obstacle, ...]:
        key = (nm, poses[nm].tobytes())
        if key not in boxes:
            boxes[key] = object_prisms(specs[nm], poses[nm])
        return boxes[key]

    held_name, X_EO = None, None
    for i, s in enumerate(segs):
        ks = np.flatnonzero(seg_idx == i)
        a, b = ends[i]
        # the transport's own destination and origin are excluded: its first knots start where the
        # previous contact ended, and the held object may still touch its last target
        tool_use = s.therblig is Therblig.USE and held_name is not None and s.obj not in (None, held_name)
        excluded = {held_name} | (set() if tool_use else {a, b, s.obj})
        obs = tuple(o for nm in poses if nm not in excluded and nm in specs for o in box_of(nm))
        sph = np.zeros((0, 4)) if X_EO is None else _held_spheres(specs[held_name], X_EO)
        tgt = s.obj if tool_use and s.obj in specs else None
        for k in ks:
            obstacles.append(obs)
            held.append(sph)
            target.append(tgt)
            # not at a transport's ends: there the held object still touches (or already touches) a surface
            held_tab[k] = (s.therblig in TRANSPORT and ks[0] < k < ks[-1]) or s.therblig in HOLD
            hand_tab[k] = s.therblig not in CONTACT
        if s.therblig is Therblig.GRASP:
            c = _contact_frame(demo, s)
            held_name, X_EO = s.obj, pose_inv(Xd_all[c]) @ problem.X_WO_demo[s.obj]
            events.append((int(ks[-1]), "close", s.obj))
        if s.therblig is Therblig.RELEASE:
            if held_name is not None:
                c = _contact_frame(demo, s)
                poses[held_name] = T_of(s.obj) @ Xd_all[c] @ X_EO
                events.append((int(ks[-1]), "open", held_name))
            held_name, X_EO = None, None
    return _KnotScene(tuple(obstacles), tuple(held), held_tab, hand_tab, tuple(events), tuple(target))


def _knot_wrenches(problem: TransferProblem, frames_a: np.ndarray, R_demo_all: np.ndarray,
                   T: np.ndarray) -> np.ndarray:
    """``(N, 6)`` the demonstrated wrench on the hand at each knot in W, moved with ``T`` and clamped to
    the problem's ``force_max``."""
    w_E = problem.demo.wrench_E[frames_a]
    R = R_demo_all[frames_a]
    f_W = np.einsum("nij,nj->ni", T[:, :3, :3] @ R, w_E[:, :3])
    m_W = np.einsum("nij,nj->ni", T[:, :3, :3] @ R, w_E[:, 3:])
    fn = np.linalg.norm(f_W, axis=1)
    scale = np.minimum(1.0, problem.limits.force_max / np.maximum(fn, 1e-12))
    return np.c_[f_W, m_W] * scale[:, None]
