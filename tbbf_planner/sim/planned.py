"""What a trajectory plans for the scene's objects: its grasps and where each object ends up.

A grasp is a ``close`` gripper event and the matching ``open`` (:func:`pair_events`). At the close the
plan fixes the hand-to-object pose ``X_HO = X_WH(q(t_close))⁻¹ X_WO``; the object follows the hand until
the open, and a released object comes to rest on what is under it (:func:`planned_object_poses`).
numpy at load time; the hand's forward kinematics (:func:`hand_poses`) builds a Drake plant when called.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["Grasp", "pair_events", "planned_object_poses", "hand_poses"]

log = logging.getLogger(__name__)


class Grasp(NamedTuple):
    """One grasp of the plan: ``obj`` held from ``t_close`` to ``t_open`` s (None: never released)."""

    obj: str
    t_close: float
    t_open: float | None


def hand_poses(q_rows: np.ndarray) -> list[np.ndarray]:
    """``X_WH`` (4x4) of the hand per arm configuration of ``q_rows (N, 7)``, from a Drake arm plant."""
    from tbbf_planner.robot.drake_plant import build_panda_plant

    p = build_panda_plant(with_scene_graph=False, add_gripper_actuators=False)
    ctx = p.plant.CreateDefaultContext()
    hand = p.plant.GetBodyByName(p.handles.description.tcp_parent, p.model_instance)
    out = []
    for q in q_rows:
        p.set_positions(ctx, q)
        out.append(p.plant.EvalBodyPoseInWorld(ctx, hand).GetAsMatrix4())
    return out


def pair_events(traj, names) -> list[Grasp]:
    """The grasps of ``traj``'s gripper events, in time order; validates the events against the object
    ``names``."""
    pending: dict[str, float] = {}
    grasps = []
    for i, ev in enumerate(sorted(traj.events, key=lambda e: e.at)):
        if ev.obj not in names:
            raise ValidationError(f"gripper event acts on unknown object {ev.obj!r}", field=f"events[{i}].object",
                                  expected=f"one of {', '.join(names) or '(no objects)'}")
        if ev.action == "close":
            if pending:
                raise ValidationError(f"close on {ev.obj!r} at {ev.at:.2f} s while holding {next(iter(pending))!r}",
                                      field=f"events[{i}]", expected="one held object at a time")
            pending[ev.obj] = ev.at
        else:
            if ev.obj not in pending:
                log.warning("open event for %r at %.2f s without a close; ignored", ev.obj, ev.at)
                continue
            grasps.append(Grasp(ev.obj, pending.pop(ev.obj), float(ev.at)))
    for obj, tc in pending.items():
        grasps.append(Grasp(obj, tc, None))
    return sorted(grasps, key=lambda g: g.t_close)


def planned_object_poses(scene, traj, *, drop_tol: float = 0.05,
                         level_tol: float = 15.0) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """Where the plan puts each object at the end, and the hand-to-object pose ``X_HO`` of each grasp.

    Objects start at their scene poses; a grasp at ``t_close`` fixes ``X_HO = X_WH(q(t_close))⁻¹ X_WO``;
    the object follows the hand until ``t_open`` and stays there (an object released with its lowest
    point at most ``drop_tol`` m above what is under it — the table, or the top of another object whose
    footprint holds the object's lowest point, such as a pad — is put down onto it, and a box or
    cylinder set down within ``level_tol`` degrees of resting on one of its faces settles onto that face,
    :func:`_settle_on_face`); an object let go higher, which may tip as it falls, is left where it was
    released. Returns (final ``X_WO`` by name, ``X_HO`` per grasp of :func:`pair_events`).
    """
    names = list(scene.object_names)
    poses = {o.name: np.asarray(o.X_WO) for o in scene.objects}
    grasps = pair_events(traj, names)
    times = [g[1] for g in grasps] + [g[2] if g[2] is not None else traj.t[-1] for g in grasps]
    X_WHs = hand_poses(np.atleast_2d(traj.at(np.array(times))[0])) if grasps else []
    X_HOs = []
    n = len(grasps)
    specs = {o.name: o.spec for o in scene.objects}
    for k, (obj, _tc, to) in enumerate(grasps):
        X_WH_c = X_WHs[k]
        X_HO = np.linalg.inv(X_WH_c) @ poses[obj]
        X_HOs.append(X_HO)
        X = X_WHs[n + k] @ X_HO
        if to is not None:  # released just above the table or an object: it comes to rest on it
            others = {m: (specs[m], poses[m]) for m in names if m != obj}
            pts = specs[obj].hull_points_O() @ X[:3, :3].T + X[:3, 3]
            support = _support_height(pts, others)
            lift = float(pts[:, 2].min()) - support
            if 0.0 < lift <= drop_tol:
                X = X.copy()
                X[2, 3] -= lift
            if -drop_tol <= lift <= drop_tol:
                X = _settle_on_face(specs[obj], X, support, level_tol)
        poses[obj] = X
    return poses, X_HOs


def _settle_on_face(spec, X: np.ndarray, support: float, level_tol: float) -> np.ndarray:
    """The pose a box (any face) or a cylinder (an end face) set down at ``X`` comes to rest in: the face
    nearest to facing down, if within ``level_tol`` degrees, turned to face down about the object's hull
    centre (the smallest rotation), its lowest point on the ``support`` height. A released block is never
    exactly level (the plan's orientation tolerances, the grasp's tracking error) and settles flat; other
    shapes, and larger tilts (the object may fall either way), are left as they are."""
    axes = {"box": (0, 1, 2), "cylinder": (2,)}.get(spec.shape)
    if axes is None:
        return X
    R = X[:3, :3]
    cands = [(sg * R[:, i]) for i in axes for sg in (1.0, -1.0)]
    a = max(cands, key=lambda v: -v[2])  # the body axis nearest the world's -z
    tilt = math.degrees(math.acos(float(np.clip(-a[2], -1.0, 1.0))))
    if tilt < 1e-9 or tilt > level_tol:
        return X
    axis = np.cross(a, [0.0, 0.0, -1.0])
    axis /= np.linalg.norm(axis)
    th = math.radians(tilt)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Rc = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)
    H = spec.hull_points_O()
    c = X[:3, :3] @ (0.5 * (H.min(axis=0) + H.max(axis=0))) + X[:3, 3]
    Y = X.copy()
    Y[:3, :3] = Rc @ R
    Y[:3, 3] = Rc @ (X[:3, 3] - c) + c
    pts = H @ Y[:3, :3].T + Y[:3, 3]
    Y[2, 3] -= float(pts[:, 2].min()) - support
    return Y


def _support_height(pts: np.ndarray, others: dict, tol: float = 0.005) -> float:
    """Height of what a released object with hull points ``pts (N, 3)`` (world) comes to rest on: the
    table (0) or the highest top, at most ``tol`` above the object's lowest point, of another object
    whose footprint (its hull's xy bounding box in its own frame) holds the lowest points' centre."""
    z_low = float(pts[:, 2].min())
    c = pts[pts[:, 2] <= z_low + 1e-3, :2].mean(axis=0)
    best = 0.0
    for spec, X in others.values():
        X = np.asarray(X, float)
        P = spec.hull_points_O() @ X[:3, :3].T + X[:3, 3]
        top = float(P[:, 2].max())
        if top > z_low + tol or top <= best:
            continue
        local = (X[:3, :3].T @ np.r_[c - X[:2, 3], 0.0])[:2]  # the centre in the object's frame (xy)
        H = spec.hull_points_O()
        if np.all(local >= H[:, :2].min(axis=0)) and np.all(local <= H[:, :2].max(axis=0)):
            best = top
    return best
