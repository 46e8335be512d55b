"""What a demonstration did to the objects it acted on, as data the simulation check compares a run with.

:func:`demo_effects` (``demo, segments -> dict``, JSON-able) measures, from the demonstration's own TCP
path, its gripper events (the end of each Grasp and Release segment, as
:meth:`~tbbf_planner.trajectory.JointPath.from_demonstration` places them) and its scene:

* per Use segment, the effect on the acted object O (its frame, where the Use begins), by ``kind``:

  - ``press``: the tool stays on one spot while in contact; ``spot_O`` (m, xy in O) is the centre of the
    tool's contact patch (its hull points within :data:`PATCH_TOL` of its lowest point) at the deepest
    press;
  - ``cover``: the tool slides over O's top while in contact (wiping, sweeping, sawing, rolling,
    scrubbing); ``raster`` is the set of :data:`CELL`-sized cells of O's top (in O) that the contact
    patch covered;
  - ``tilt``: the held object turns above O without touching it and turns back (pouring); ``tilt_deg``
    is the largest angle of its axis from the vertical, ``spot_O`` where its pour point (the lowest
    point of its top face) is at that instant;
  - ``dip``: the held object turns and touches O's top (a spoon scooping from a container); at the
    deepest dip, ``point_T`` (m, in the held object's own frame) is its scoop point (:func:`scoop_point`:
    the point of its lowest edge nearest O's axis, where it goes into the content), ``spot_O`` that
    point in O and ``tilt_deg`` the tilt there;
  - ``turn``: the held object turns and stays turned (a flip): judged by where it is put down;
  - ``none``: nothing of the above (no tool, or no contact and no turn).

  In contact, it also gives the demonstrated contact force ``force`` (N: the magnitude of the wrist
  force in W less its median over the segment's frames out of contact, i.e. less the payload's weight
  and the sensor's offset; normal force and friction together, as the judge measures the force between
  the robot side and O, :class:`~tbbf_planner.sim.criteria.UseBand`): ``p10``, ``p50``, ``p90`` and
  ``max`` over the contact frames, and
  ``core_p50`` over their span without its first and last :data:`CORE_EDGE` (without the force's
  rise and fall at the touch-down and lift-off), and ``series``, the force of every frame of the Use
  in order (0 N where the tool is not in contact: a brush lifted on its return strokes), from which
  the judge takes the demonstration's pressed force and its share of not pressing
  (:mod:`~tbbf_planner.sim.task_criteria`).
  A demonstration is "in contact" where the tool's lowest point is within :data:`CONTACT_GAP` of O's
  top and its contact patch is over O's top (a point of it, or a raster cell under it) (a saw's blade across a beam narrower
  than its stroke is in contact where its middle is over the beam); the weight is measured where the
  lowest point is higher;
* per Release segment, the released object's final pose ``X_SO`` relative to its support S (the
  segment's object; for an object put back where it was picked — the segment names the object itself
  — relative to its own start pose), after it comes to rest on what is under it (as
  :func:`~tbbf_planner.sim.planned.planned_object_poses` puts a released object down).

The same measurements (:func:`patch_centre`, :func:`tilt_of`, :func:`pour_point`, :class:`Raster`) are
made on a simulated run by :func:`effect_results`, from the logged object poses and the contact force
between the robot side (the hand and the object it holds) and O; a dip's spot is where the run's tool
pose at its strongest contact puts the demonstrated ``point_T`` (in the best of the tool's equivalent
frames: a box held half a turn round is the same box). A dip's contact is the tool's own (the log's
``touch_body``): a finger or the hand touching the container fails ``dip_hand_apart``. Only numpy is
imported at load time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tbbf_planner.geometry import pose_inv

__all__ = ["demo_effects", "effect_results", "Raster", "patch_centre", "scoop_point", "tilt_of", "pour_point",
           "EFFECTS_FORMAT", "CELL", "PATCH_TOL", "CONTACT_GAP"]

EFFECTS_FORMAT = "tbbf.demo_effects"
#: m, the side of a raster cell of a covered area.
CELL = 0.005
#: m, hull points of a tool within this of its lowest point form its contact patch.
PATCH_TOL = 0.003
#: m, a demonstration's tool touches O where its lowest point is at most this above O's top.
CONTACT_GAP = 0.003
#: m, the largest travel of the patch's centre in contact for a ``press`` (else ``cover``).
PRESS_TRAVEL = 0.015
#: share of the contact's span left out at each end for ``force["core_p50"]`` (the tool's touch-down and
#: lift-off, where the force ramps; as the sustained force band's ``edge_fraction``).
CORE_EDGE = 0.15
#: deg, the smallest tilt of a held object that makes a Use a ``tilt``, ``dip`` or ``turn``.
MIN_TILT = 15.0
#: deg, a ``turn`` keeps at least this much of its tilt at the end of the Use.
KEPT_TURN = 45.0


# ------------------------------------------------------------------------------------ shared geometry
def _apply(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ X[:3, :3].T + X[:3, 3]


def patch_centre(P_O: np.ndarray, X_WT: np.ndarray, tol: float = PATCH_TOL) -> tuple[np.ndarray, np.ndarray]:
    """The contact patch of a tool with hull points ``P_O (N, 3)`` at ``X_WT``: ``(centre (3,), points (M, 3))``
    in W, the hull points within ``tol`` of the lowest."""
    P = _apply(X_WT, P_O)
    pts = P[P[:, 2] <= P[:, 2].min() + tol]
    return pts.mean(axis=0), pts


def scoop_point(P_O: np.ndarray, X_WT: np.ndarray, X_WO: np.ndarray) -> np.ndarray:
    """(3,) in the tool's own frame, the scoop point of a tool with hull points ``P_O (N, 3)`` at ``X_WT``
    dipping into an object whose frame is ``X_WO``: the point of the tool's lowest edge nearest the
    object's z axis in xy. The lowest edge joins the tool's lowest hull point to the lowest of the hull
    points that differ from it in one coordinate only (a box's corners along its edges): a spoon rolled
    onto the long edge of its lower face, lying across a bowl, scoops where that edge crosses the bowl's
    middle, wherever a slight pitch puts its lowest corner. A tool without such an edge scoops at its
    lowest hull point. Found once, on the demonstration, the point is then fixed to the tool: a run is
    judged by where its pose puts that same point (:func:`effect_results`)."""
    P_O = np.asarray(P_O, dtype=float)
    P = _apply(X_WT, P_O)
    i = int(np.argmin(P[:, 2]))
    one = np.count_nonzero(np.abs(P_O - P_O[i]) > 1e-9, axis=1) == 1
    if not one.any():
        return P_O[i].copy()
    j = int(np.flatnonzero(one)[np.argmin(P[one, 2])])
    a, ab = P[i, :2], P[j, :2] - P[i, :2]
    s = float(np.clip((np.asarray(X_WO, float)[:2, 3] - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
    return P_O[i] + s * (P_O[j] - P_O[i])


def tilt_of(X_WT: np.ndarray) -> float:
    """deg, the angle of the object's z axis from the world's vertical."""
    return math.degrees(math.acos(float(np.clip(X_WT[2, 2], -1.0, 1.0))))


def pour_point(P_O: np.ndarray, X_WT: np.ndarray, tol: float = PATCH_TOL) -> np.ndarray:
    """(3,) in W, where the object's content leaves it when tilted: the midpoint of the lowest edge of a box's
    top face (whichever way its long axis leans), or the centre of a cylinder's lowest rim points (its top
    hull points within ``tol`` of the lowest)."""
    top = P_O[P_O[:, 2] >= P_O[:, 2].max() - 1e-9]
    P = _apply(X_WT, top)
    if len(top) == 4:  # a box's top face: its four edges join corners that differ in one coordinate
        edges = [(i, j) for i in range(4) for j in range(i + 1, 4)
                 if np.count_nonzero(np.abs(top[i, :2] - top[j, :2]) > 1e-9) == 1]
        i, j = min(edges, key=lambda e: P[e[0], 2] + P[e[1], 2])
        return 0.5 * (P[i] + P[j])
    return P[P[:, 2] <= P[:, 2].min() + tol].mean(axis=0)


def _rz(a: float) -> np.ndarray:
    X = np.eye(4)
    X[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return X


def _in_frame(X_WO: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    return X_WO[:3, :3].T @ (np.asarray(p_W) - X_WO[:3, 3])


def _hull2(P: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise, (M, 2)) of 2-D points (monotone chain)."""
    pts = sorted(set(map(tuple, np.round(P, 9))))
    if len(pts) <= 2:
        return np.array(pts, dtype=float)

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) -
                                     (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _inside(poly: np.ndarray, q: np.ndarray, pad: float = 0.0) -> np.ndarray:
    """Which points ``q (K, 2)`` lie inside the convex polygon ``poly`` (ccw), grown by ``pad`` m; a polygon
    of 1 or 2 points is a point or a segment (then within ``pad``)."""
    if len(poly) < 3:
        a = poly[0]
        b = poly[-1]
        ab = b - a
        s = np.clip(((q - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
        return np.linalg.norm(q - (a + s[:, None] * ab), axis=1) <= pad
    ok = np.ones(len(q), dtype=bool)
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        e = b - a
        n = np.array([e[1], -e[0]]) / max(float(np.hypot(*e)), 1e-18)  # outward normal of a ccw edge
        ok &= (q - a) @ n <= pad
    return ok


class Raster:
    """Cells of side ``cell`` m of an object's top face, in its frame O: the cell centres inside its
    footprint (the convex hull of its hull points in xy)."""

    def __init__(self, target_P_O: np.ndarray, cell: float = CELL) -> None:
        self.cell = float(cell)
        xy = np.asarray(target_P_O, dtype=float)[:, :2]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        self.shape = tuple(int(v) for v in np.maximum(np.ceil((hi - lo) / cell), 1))
        self.origin = lo + 0.5 * cell
        ii, jj = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        self.centres = np.stack([ii.ravel(), jj.ravel()], axis=1) * cell + self.origin
        self.footprint = _inside(_hull2(xy), self.centres)

    def mark(self, patch_O: np.ndarray) -> np.ndarray:
        """Flat indices of the footprint cells whose centres lie under a contact patch ``patch_O (M, 2+)``
        (in O, xy used)."""
        poly = _hull2(np.asarray(patch_O)[:, :2])
        return np.flatnonzero(self.footprint & _inside(poly, self.centres, pad=0.5 * self.cell * (len(poly) < 3)))

    def to_dict(self, cells: np.ndarray) -> dict:
        return {"cell": self.cell, "origin": self.origin.tolist(), "shape": list(self.shape),
                "cells": sorted(int(c) for c in cells)}


def covered_cells(raster: Raster, tool_P_O: np.ndarray, X_WT: np.ndarray, X_WO: np.ndarray) -> np.ndarray:
    """Flat raster indices covered by the contact patches of the tool at the poses ``X_WT (K, 4, 4)``, the
    target at ``X_WO (K, 4, 4)``."""
    out: set[int] = set()
    for Xt, Xo in zip(X_WT, X_WO):
        _, pts = patch_centre(tool_P_O, Xt)
        out.update(raster.mark(np.array([_in_frame(Xo, p) for p in pts])).tolist())
    return np.array(sorted(out), dtype=int)


# ------------------------------------------------------------------------------------ the demonstration
def tcp_poses(demo) -> np.ndarray:
    """``(n, 4, 4)`` X_WE of the demonstration's frames."""
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (demo.n_frames, 1, 1))
    X[:, :3, :3] = Rotation.from_rotvec(np.asarray(demo.rvec_WE)).as_matrix()
    X[:, :3, 3] = demo.p_WE
    return X


def _put_down(spec, X: np.ndarray, others: dict) -> np.ndarray:
    """Where a released object at ``X`` comes to rest (the rule of ``planned_object_poses``)."""
    from tbbf_planner.sim.planned import _settle_on_face, _support_height

    pts = spec.hull_points_O() @ X[:3, :3].T + X[:3, 3]
    support = _support_height(pts, others)
    lift = float(pts[:, 2].min()) - support
    if 0.0 < lift <= 0.05:
        X = X.copy()
        X[2, 3] -= lift
    if -0.05 <= lift <= 0.05:
        X = _settle_on_face(spec, X, support, 15.0)
    return X


def object_tracks(demo, segments: Sequence, scene) -> tuple[dict[str, np.ndarray], list[str], list[dict]]:
    """Every object's pose per demonstration frame, the held object per frame ("" for none) and the
    releases ``{segment, object, support, frame, X_WO}``: an object is held from the end of its Grasp
    segment (the close) to the end of the next Release segment (the open), at the grasp X_OE it had at
    the close, and is then put down onto what is under it."""
    from tbbf_planner.therbligs import Therblig

    n = demo.n_frames
    X_WE = tcp_poses(demo)
    specs = {o.name: o.spec for o in scene.objects}
    cur = {o.name: np.asarray(o.X_WO, dtype=float) for o in scene.objects}
    tracks = {k: np.repeat(v[None], n, axis=0) for k, v in cur.items()}
    held = [""] * n
    releases: list[dict] = []
    grip: tuple[str, np.ndarray, int] | None = None
    for i, s in enumerate(segments):
        k = min(int(s.stop), n - 1)
        if s.therblig is Therblig.GRASP and s.obj and grip is None:
            grip = (s.obj, pose_inv(cur[s.obj]) @ X_WE[k], k)
        elif s.therblig is Therblig.RELEASE and grip is not None:
            obj, X_OE, k0 = grip
            tracks[obj][k0:k + 1] = X_WE[k0:k + 1] @ pose_inv(X_OE)
            for j in range(k0, k + 1):
                held[j] = obj
            others = {m: (specs[m], cur[m]) for m in cur if m != obj}
            cur[obj] = _put_down(specs[obj], X_WE[k] @ pose_inv(X_OE), others)
            tracks[obj][k + 1:] = cur[obj]
            support = s.obj if s.obj and s.obj != obj else None
            releases.append({"segment": i, "object": obj, "support": support, "frame": k, "X_WO": cur[obj]})
            grip = None
    if grip is not None:
        obj, X_OE, k0 = grip
        tracks[obj][k0:] = X_WE[k0:] @ pose_inv(X_OE)
        for j in range(k0, n):
            held[j] = obj
    return tracks, held, releases


def _contact_force(demo, frames: np.ndarray, contact: np.ndarray, free: np.ndarray) -> dict | None:
    """The demonstrated contact force over ``frames`` where ``contact``: the magnitude of the wrist force
    in W less its median over the ``free`` frames (the tool's lowest point above the object's top: the
    payload's weight and the sensor's offset; a tool whose patch is in part beside its object, such as a
    saw's blade across a beam, is not free there). The magnitude, not the vertical part: the judge's
    force on an object is the magnitude of the contact force, friction included (a sponge sliding at
    a friction of 0.6 is 1.17 times its normal force)."""
    if not contact.any() or not free.any():
        return None
    X_WE = tcp_poses(demo)[frames]
    f_W = np.einsum("kij,kj->ki", X_WE[:, :3, :3], np.asarray(demo.wrench_E)[frames, :3])
    fz = np.linalg.norm(f_W - np.median(f_W[free], axis=0), axis=1)
    c = fz[contact]
    idx = np.flatnonzero(contact)
    edge = CORE_EDGE * (idx[-1] - idx[0])
    core = fz[idx[(idx >= idx[0] + edge) & (idx <= idx[-1] - edge)]]
    return {"p10": float(np.percentile(c, 10)), "p50": float(np.percentile(c, 50)),
            "p90": float(np.percentile(c, 90)), "max": float(c.max()), "frames": int(contact.sum()),
            "core_p50": float(np.median(core)),
            "series": [round(float(v), 4) for v in np.where(contact, fz, 0.0)]}


def _use_effect(demo, seg, tracks, held, scene) -> dict:
    """The effect of one Use segment (module docstring)."""
    frames = np.arange(int(seg.start), int(seg.stop))
    target = seg.obj
    tool = held[int(seg.start)] or None
    eff: dict[str, Any] = {"object": target, "tool": tool, "kind": "none",
                           "t_start": float(demo.t[frames[0]]), "t_stop": float(demo.t[frames[-1]])}
    if tool is None or target is None or tool == target:
        return eff
    tP = scene.object(tool).spec.hull_points_O()
    oP = scene.object(target).spec.hull_points_O()
    X_T, X_O = tracks[tool][frames], tracks[target][frames]
    top = float(_apply(X_O[0], oP)[:, 2].max())
    patches = [patch_centre(tP, X) for X in X_T]
    cen = np.array([c for c, _ in patches])
    cen_O = np.array([_in_frame(X_O[0], c) for c in cen])
    raster, foot = Raster(oP), _hull2(oP[:, :2])
    over = np.zeros(len(patches), dtype=bool)
    for j, (_, pts) in enumerate(patches):
        q = np.array([_in_frame(X_O[0], p) for p in pts])
        over[j] = bool(_inside(foot, q[:, :2]).any()) or raster.mark(q).size > 0
    low = cen[:, 2] <= top + CONTACT_GAP
    contact = low & over
    tilts = np.array([tilt_of(X) for X in X_T])
    tilt0 = tilts[0]
    k_tilt = int(np.argmax(tilts))
    turned = tilts[k_tilt] - tilt0 >= MIN_TILT
    eff["top_z"] = top
    if turned and tilts[-1] - tilt0 >= KEPT_TURN:
        eff.update(kind="turn", tilt_deg=float(tilts[k_tilt]))
    elif turned and contact.any():
        k = int(np.flatnonzero(contact)[np.argmin(cen[contact, 2])])
        p_T = scoop_point(tP, X_T[k], X_O[0])
        spot = _in_frame(X_O[0], _apply(X_T[k], p_T[None])[0])
        eff.update(kind="dip", spot_O=spot[:2].tolist(), point_T=p_T.tolist(), tilt_deg=float(tilts[k]),
                   depth=float(top - cen[k, 2]), t=float(demo.t[frames[k]]))
    elif turned:
        pp = _in_frame(X_O[0], pour_point(tP, X_T[k_tilt]))
        eff.update(kind="tilt", tilt_deg=float(tilts[k_tilt]), spot_O=pp[:2].tolist(), height=float(pp[2]),
                   t=float(demo.t[frames[k_tilt]]))
    elif contact.sum() >= 2:
        c = cen_O[contact, :2]
        travel = float(np.linalg.norm(c.max(axis=0) - c.min(axis=0)))
        if travel <= PRESS_TRAVEL:
            k = int(np.flatnonzero(contact)[np.argmin(cen[contact, 2])])
            eff.update(kind="press", spot_O=cen_O[k, :2].tolist(), t=float(demo.t[frames[k]]), travel=travel)
        else:
            eff.update(kind="cover", raster=_demo_raster(oP, tP, X_T, X_O, contact), travel=travel)
    force = _contact_force(demo, frames, contact, ~low)
    if force is not None:
        eff["force"] = force
    return eff


def _demo_raster(oP, tP, X_T, X_O, contact, substeps: int = 4) -> dict:
    """The raster of the cells covered in contact, the poses between consecutive contact frames
    interpolated (a 10-Hz recording of a stroke moves the tool a few cm per frame)."""
    from tbbf_planner.geometry import interpolate_pose

    raster = Raster(oP)
    poses = []
    idx = np.flatnonzero(contact)
    for a, b in zip(idx[:-1], idx[1:]):
        if b == a + 1:
            poses.extend(interpolate_pose(X_T[a], X_T[b], np.arange(substeps) / substeps))
        else:
            poses.append(X_T[a])
    poses.append(X_T[idx[-1]])
    P = np.array(poses)
    cells = covered_cells(raster, tP, P, np.repeat(X_O[:1], len(P), axis=0))
    d = raster.to_dict(cells)
    d["area"] = float(len(cells) * raster.cell ** 2)
    return d


def demo_effects(demo, segments: Sequence | None = None, *, scene=None) -> dict:
    """What ``demo`` did to its objects (module docstring), JSON-able.

    Args:
        demo: a :class:`~tbbf_planner.demo.Demonstration` with its scene.
        segments: its therblig segments with the object each acts on (default ``demo.segments``).
        scene: the demonstration's :class:`~tbbf_planner.scene.Scene` (default ``Scene.from_dict(demo.scene)``).

    Returns:
        ``{"format", "version", "task", "uses": [per Use segment, in order: {"segment", "object", "tool",
        "kind", "t_start", "t_stop", ...}], "placements": [per Release: {"segment", "object", "support",
        "X_SO"}]}``.
    """
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.therbligs import Therblig

    segs = list(demo.segments if segments is None else segments)
    if scene is None:
        if demo.scene is None:
            raise ValidationError("the demonstration has no scene", field="scene", file=demo.source)
        from tbbf_planner.scene import Scene

        scene = Scene.from_dict(demo.scene)
    if not segs:
        raise ValidationError("no segments to measure effects on", field="segments", file=demo.source)
    tracks, held, releases = object_tracks(demo, segs, scene)
    uses = []
    for i, s in enumerate(segs):
        if s.therblig is Therblig.USE:
            uses.append({"segment": i, **_use_effect(demo, s, tracks, held, scene)})
    placements = []
    for r in releases:
        S = r["support"]
        X_WS = tracks[S][r["frame"]] if S else np.asarray(scene.object(r["object"]).X_WO, dtype=float)
        placements.append({"segment": r["segment"], "object": r["object"], "support": S,
                           "X_SO": (pose_inv(X_WS) @ r["X_WO"]).tolist()})
    return {"format": EFFECTS_FORMAT, "version": 1, "task": demo.meta.get("task"), "uses": uses,
            "placements": placements}


# ------------------------------------------------------------------------------------ a simulated run
def _result(name, value, threshold, passed, unit, sense, seg, detail):
    from tbbf_planner.sim.report import CriterionResult

    return CriterionResult(name, float(value), float(threshold), bool(passed), unit, sense, seg, "U", detail)


def _window(log, e) -> np.ndarray:
    return np.flatnonzero((log.t >= e.t_start) & (log.t < e.t_stop))


#: rad, the step over which a continuous symmetry (a round object) is searched for its best equivalent frame.
SYMMETRY_STEP = math.radians(2.0)


def symmetry_turns(sigma: float) -> np.ndarray:
    """The turns (rad, about the object's own z axis) that map a shape of yaw symmetry ``sigma`` onto itself:
    ``[0]`` for none (``2 pi``), ``k sigma`` for a discrete one, a :data:`SYMMETRY_STEP` grid for a continuous
    one (``0``)."""
    if sigma >= 2 * math.pi - 1e-9:
        return np.zeros(1)
    if sigma <= 1e-9:
        return np.arange(0.0, 2 * math.pi, SYMMETRY_STEP)
    return sigma * np.arange(int(round(2 * math.pi / sigma)))


def _turned_xy(p: np.ndarray, a: float) -> np.ndarray:
    c, s_ = math.cos(a), math.sin(a)
    return np.asarray(p, float)[..., :2] @ np.array([[c, s_], [-s_, c]])


def demo_cell_centres(d_raster: dict) -> np.ndarray:
    """``(n, 2)`` m: the centres, in O, of the demonstrated cells of a saved raster (its ``cell``, ``origin``,
    ``shape`` and flat ``cells``). Positions, not indices: the judge's raster of the true object need not
    be the same grid (a perceived plate 0.5 mm smaller than the true one has one cell fewer per row)."""
    cells = np.asarray(d_raster["cells"], dtype=int)
    if cells.size == 0:
        return np.zeros((0, 2))
    ij = np.stack(np.unravel_index(cells, tuple(int(v) for v in d_raster["shape"])), axis=1)
    return ij * float(d_raster["cell"]) + np.asarray(d_raster["origin"], dtype=float)[:2]


def _best_cover(raster: Raster, want_xy: np.ndarray, got: np.ndarray, sigma: float) -> tuple[float, float]:
    """The largest fraction of the demonstrated cells (their centres ``want_xy (n, 2)`` in O) covered by the
    cells ``got`` of ``raster`` over the equivalent frames of a target of yaw symmetry ``sigma`` (the
    demonstrated cells turned about O's z axis), and that turn. A demonstrated cell outside ``raster``'s
    footprint counts as not covered."""
    want_xy = np.asarray(want_xy, dtype=float).reshape(-1, 2)
    got_set = np.zeros(int(np.prod(raster.shape)), dtype=bool)
    got_set[got] = True
    best, best_a = 0.0, 0.0
    for a in symmetry_turns(sigma):
        ij = np.round((_turned_xy(want_xy, a) - raster.origin) / raster.cell).astype(int)
        ok = np.all((ij >= 0) & (ij < np.array(raster.shape)), axis=1)
        flat = np.ravel_multi_index(ij[ok].T, raster.shape) if ok.any() else np.zeros(0, int)
        frac = float(got_set[flat].sum()) / max(len(want_xy), 1)
        if frac > best + 1e-12:
            best, best_a = frac, float(a)
    return best, best_a


def _best_spot(p: np.ndarray, spot: np.ndarray, sigma: float) -> float:
    """m, the distance in xy from ``p`` to the demonstrated ``spot`` in the best equivalent frame of O."""
    p, spot = np.asarray(p, float)[:2], np.asarray(spot, float)[:2]
    if sigma <= 1e-9:
        return abs(float(np.linalg.norm(p)) - float(np.linalg.norm(spot)))
    return min(float(np.linalg.norm(p - _turned_xy(spot, a))) for a in symmetry_turns(sigma))


def _scoop_spot(e, X_WT: np.ndarray, X_WO: np.ndarray, spot: np.ndarray) -> tuple[np.ndarray, float]:
    """xy in O of the demonstrated scoop point ``e.demo["point_T"]`` (in the tool's frame) at the tool pose
    ``X_WT``, in the best of the tool's equivalent frames (its ``tool_symmetry``: the one nearest the
    demonstrated ``spot``), and that frame's turn (rad)."""
    p_T = np.r_[np.asarray(e.demo["point_T"], dtype=float), 1.0]
    best = None
    for a in symmetry_turns(e.tool_symmetry):
        p = _in_frame(X_WO, (X_WT @ _rz(float(a)) @ p_T)[:3])[:2]
        dist = _best_spot(p, spot, e.target_symmetry)
        if best is None or dist < best[0] - 1e-12:
            best = (dist, p, float(a))
    return best[1], best[2]


def _hand_apart(i: int, e, log, k: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, Any]:
    """A dip's contact force on ``e.obj`` over the samples ``k`` split by the body that made it (the log's
    ``touch_body``, the robot-side body of each sample's strongest pair with the object): ``(the tool's
    force (the samples where another body made the contact set to 0), the criterion
    ``dip_hand_apart[i:obj]``)``, which fails where a body of the robot other than the tool (a finger, the
    hand) touched the object with at least ``contact_min``. A sample whose body is not named ("") counts as
    the tool's."""
    names = log.touch_body.get(e.obj) if log.touch_body else None
    body = np.array([str(b) for b in names[k]], dtype=object) if names is not None and k.size else \
        np.full(k.size, "", dtype=object)
    hand = (body != "") & (body != e.tool)
    f_hand = np.where(hand, f, 0.0)
    name = f"dip_hand_apart[{i}:{e.obj}]"
    if k.size and float(f_hand.max()) >= e.contact_min:
        j = int(np.argmax(f_hand))
        res = _result(name, f_hand[j], e.contact_min, False, "N", "<", e.segment,
                      f"{body[j]} (not the held {e.tool}) touched {e.obj} with {f_hand[j]:.2f} N at "
                      f"t = {log.t[k[j]]:.2f} s (the hand must stay out of what the tool dips into)")
    else:
        fh = float(f_hand.max(initial=0.0))
        res = _result(name, fh, e.contact_min, True, "N", "<", e.segment,
                      f"only {e.tool} touched {e.obj} (the hand's largest contact {fh:.2f} N; "
                      f"margin {e.contact_min - fh:+.2f} N)")
    return np.where(hand, 0.0, f), res


def _use_effect_results(i: int, e, log) -> list:
    """The criteria of one :class:`~tbbf_planner.sim.criteria.UseEffect` on ``log`` (module docstring)."""
    k = _window(log, e)
    seg, d = e.segment, e.demo
    f = log.touches.get(e.obj, np.zeros(log.t.size))[k] if k.size else np.zeros(0)
    X_T, X_O = log.object_poses[e.tool][k], log.object_poses[e.obj][k]
    touched = f >= e.contact_min
    if e.kind == "cover":
        raster = Raster(e.target_points, float(d["raster"]["cell"]))
        want = demo_cell_centres(d["raster"])
        got = covered_cells(raster, e.tool_points, X_T[touched], X_O[touched]) if touched.any() else np.zeros(0, int)
        frac, turn = _best_cover(raster, want, got, e.target_symmetry) if len(want) else (0.0, 0.0)
        frame = f", in {e.obj}'s frame turned {math.degrees(turn):.0f} deg (its symmetry)" if turn else ""
        return [_result(f"cover[{i}:{e.obj}]", frac, e.min_cover, frac >= e.min_cover, "fraction", ">=", seg,
                        f"{frac:.1%} of the demonstrated {len(want)} cells ({d['raster']['cell'] * 1e3:g} mm) of "
                        f"{e.obj} covered by {e.tool} in contact (>= {e.contact_min:g} N{frame}; "
                        f"margin {frac - e.min_cover:+.3f})")]
    spot = np.asarray(d["spot_O"], dtype=float)
    if e.kind == "tilt":
        tilts = np.array([tilt_of(X) for X in X_T]) if k.size else np.zeros(1)
        j = int(np.argmax(tilts))
        want = float(d["tilt_deg"]) - e.tilt_tol_deg
        out = [_result(f"tilt_angle[{i}:{e.obj}]", tilts[j], want, tilts[j] >= want, "deg", ">=", seg,
                       f"{e.tool} tilted {tilts[j]:.1f} deg, demonstrated {float(d['tilt_deg']):.1f} deg "
                       f"(margin {tilts[j] - want:+.1f} deg)")]
        p = _in_frame(X_O[j], pour_point(e.tool_points, X_T[j]))[:2] if k.size else np.full(2, np.inf)
        what = "pour point"
    else:  # press / dip: at the strongest contact with the object
        out, hidden = [], ""
        if e.kind == "dip":  # the tool dips, the hand holding it stays out of the container
            f_all = f
            f, hand_result = _hand_apart(i, e, log, k, f)
            touched = f >= e.contact_min
            out.append(hand_result)
            n_hid = int(np.count_nonzero((f_all >= e.contact_min) & ~touched))
            hidden = f" (another body's stronger contact hid its own in {n_hid} samples)" if n_hid else ""
        if not touched.any():
            return out + [_result(f"{e.kind}_contact[{i}:{e.obj}]", float(f.max(initial=0.0)), e.contact_min, False,
                                  "N", ">=", seg,
                                  f"{e.tool} never touched {e.obj} (>= {e.contact_min:g} N) in the interval{hidden}")]
        j = int(np.argmax(f))
        out.append(_result(f"{e.kind}_contact[{i}:{e.obj}]", f[j], e.contact_min, True, "N", ">=", seg,
                           f"peak contact force of {e.tool} on {e.obj} {f[j]:.2f} N at t = {log.t[k[j]]:.2f} s"))
        if e.kind == "dip":  # the demonstration's scoop point, fixed to the tool, where the run's pose puts it
            p, turn = _scoop_spot(e, X_T[j], X_O[j], spot)
            what = "scoop point" + (f" (in its frame turned {math.degrees(turn):.0f} deg, its symmetry)"
                                    if turn else "")
        else:
            p = _in_frame(X_O[j], patch_centre(e.tool_points, X_T[j])[0])[:2]
            what = "contact patch centre"
    dist = _best_spot(p, spot, e.target_symmetry)
    out.append(_result(f"{e.kind}_spot[{i}:{e.obj}]", dist, e.spot_tol, dist <= e.spot_tol, "m", "<=", seg,
                       f"{e.tool}'s {what} at {np.round(p, 4).tolist()} m in {e.obj}, demonstrated "
                       f"{np.round(spot, 4).tolist()} m (margin {e.spot_tol - dist:+.4f} m)"))
    if e.kind in ("tilt", "dip"):
        r = float(np.linalg.norm(p))
        out.append(_result(f"{e.kind}_over_opening[{i}:{e.obj}]", r, e.opening, r <= e.opening, "m", "<=", seg,
                           f"{e.tool}'s {what} {r:.4f} m from {e.obj}'s axis, opening {e.opening:.4f} m "
                           f"(margin {e.opening - r:+.4f} m)"))
    return out


def _symmetries(kind: str) -> list[np.ndarray]:
    if kind == "box":
        return [np.diag(v) for v in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]
    return [np.eye(3)]


def _placement_results(p, log) -> list:
    """Position (of the hull centre) and orientation (up to the object's symmetry) of a placed object's last
    logged pose against the demonstrated pose relative to its support."""
    from tbbf_planner.sim.report import CriterionResult

    X_WS = log.object_poses[p.support][-1] if p.support else log.object_poses[p.obj][0]
    got = log.object_poses[p.obj][-1]
    c = np.r_[p.centre_O, 1.0]
    turns = symmetry_turns(p.support_symmetry) if p.support else np.zeros(1)
    wants = [X_WS @ _rz(a) @ p.X_SO for a in turns]  # the support's equivalent frames
    dps = [float(np.linalg.norm((got @ c)[:3] - (w @ c)[:3])) for w in wants]
    want, dp = wants[int(np.argmin(dps))], min(dps)
    if p.symmetry == "cylinder":
        da = math.degrees(math.acos(float(np.clip(got[:3, 2] @ want[:3, 2], -1.0, 1.0))))
    else:
        da = min(math.degrees(math.acos(float(np.clip((np.trace(want[:3, :3].T @ got[:3, :3] @ S) - 1) / 2, -1, 1))))
                 for S in _symmetries(p.symmetry))
    rel = f"relative to {p.support}" if p.support else "relative to its start pose"
    return [CriterionResult(f"placed_position[{p.obj}]", dp, p.position_tol, dp <= p.position_tol, "m", "<=",
                            detail=f"centre {dp * 1e3:.1f} mm from the demonstrated pose {rel} "
                                   f"(margin {p.position_tol - dp:+.4f} m)"),
            CriterionResult(f"placed_orientation[{p.obj}]", da, p.angle_tol_deg, da <= p.angle_tol_deg, "deg", "<=",
                            detail=f"{da:.1f} deg from the demonstrated orientation {rel} ({p.symmetry} symmetry; "
                                   f"margin {p.angle_tol_deg - da:+.1f} deg)")]


def effect_results(criteria, log) -> list:
    """The task-effect criteria of ``criteria`` (its ``effects`` and ``placements``) checked on ``log``: one
    :class:`~tbbf_planner.sim.report.CriterionResult` per check, each with its margin in ``detail``."""
    out: list = []
    for i, e in enumerate(criteria.effects):
        out += _use_effect_results(i, e, log)
    for p in criteria.placements:
        out += _placement_results(p, log)
    return out
