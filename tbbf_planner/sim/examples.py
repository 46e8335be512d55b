"""A small pick-and-place example for the simulation check (tests, benchmarks, the CLI's demo).

:func:`pick_place_example` builds a scene with one block (and optionally a distractor) and a hand-made
:class:`~tbbf_planner.trajectory.TimedTrajectory`: approach, descend, close, lift, carry, lower, open,
retreat — a top-down TCP path tracked by :meth:`PandaKinematics.ik_track`, sampled at ``rate`` Hz with
``dq``/``ddq`` from a cubic spline.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["PickPlaceExample", "pick_place_example", "pick_place_scene"]

#: TCP orientation of a top-down grasp: hand x along W x, z pointing down.
R_DOWN = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True, eq=False)
class PickPlaceExample:
    """scene, traj (with gripper events), the block's name, its pick and place poses X_WO (4x4)."""

    scene: object
    traj: object
    block: str
    X_WO_pick: np.ndarray
    X_WO_place: np.ndarray
    use_interval: tuple[float, float] | None = None


def pick_place_scene(pick_xy=(0.5, -0.15), *, distractor_xy=None, distractor_height: float = 0.12):
    """A scene with a 5 x 5 x 8 cm, 0.2 kg block at ``pick_xy`` and, if ``distractor_xy`` is given, a
    cylinder "bottle" (radius 3 cm) there."""
    from tbbf_planner.scene import ObjectSpec, Scene, SceneObject

    block = ObjectSpec("block", "box", (0.05, 0.05, 0.08), 0.2, color=(0.9, 0.3, 0.2), category="tool")
    objs = [SceneObject(block, pick_xy[0], pick_xy[1], 0.0)]
    if distractor_xy is not None:
        bottle = ObjectSpec("bottle", "cylinder", (0.03, distractor_height), 0.3, color=(0.2, 0.4, 0.9),
                            category="distractor")
        objs.append(SceneObject(bottle, distractor_xy[0], distractor_xy[1], 0.0))
    return Scene(objects=tuple(objs))


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _pose(xy, z: float) -> np.ndarray:
    """A top-down TCP pose X_WE at ``xy``, height ``z``."""
    X = np.eye(4)
    X[:3, :3] = R_DOWN
    X[:3, 3] = [xy[0], xy[1], z]
    return X


def _keyframes(pick_xy, place_xy, *, carry_height: float, grasp_height: float, move_time: float,
               hold_time: float, repeat: int, press_depth: float, press_time: float) -> list[tuple]:
    """``(X_WE, duration to reach it s, therblig of the move, event at the start of that move or None)``
    per keyframe.
    A "close" starts the grasp hold, an "open" the release hold, a "use" the press."""
    from tbbf_planner.therbligs import Therblig

    keys: list[tuple[np.ndarray, float, Therblig, str | None]] = []
    a, b = pick_xy, place_xy
    keys.append((_pose(a, carry_height), move_time, Therblig.TRANSPORT_EMPTY, None))
    for r in range(repeat):
        src, dst = (a, b) if r % 2 == 0 else (b, a)
        keys.append((_pose(src, grasp_height), move_time, Therblig.TRANSPORT_EMPTY, None))
        keys.append((_pose(src, grasp_height), hold_time, Therblig.GRASP, "close"))
        keys.append((_pose(src, carry_height), move_time, Therblig.TRANSPORT_LOADED, None))
        keys.append((_pose(dst, carry_height), move_time, Therblig.TRANSPORT_LOADED, None))
        keys.append((_pose(dst, grasp_height + 0.002), move_time, Therblig.TRANSPORT_LOADED, None))
        if press_depth > 0 and r == 0:
            keys.append((_pose(dst, grasp_height - press_depth), press_time / 2, Therblig.USE, "use"))
            keys.append((_pose(dst, grasp_height + 0.002), press_time / 2, Therblig.USE, None))
        keys.append((_pose(dst, grasp_height + 0.002), hold_time, Therblig.RELEASE, "open"))
        keys.append((_pose(dst, carry_height), move_time, Therblig.TRANSPORT_EMPTY, None))
    return keys


def _sample_path(keys: list[tuple], X0: np.ndarray, rate: float):
    """The TCP path through ``keys`` from ``X0``, min-jerk in position and slerped in rotation, sampled at
    ``rate`` Hz; returns (times (N,), poses (N, 4, 4), therblig per sample, events ``(t, action)``, the
    Use interval or None)."""
    from scipy.spatial.transform import Rotation, Slerp

    from tbbf_planner.therbligs import Therblig

    dt = 1.0 / rate
    t_all, X_all, th_all = [0.0], [X0], [Therblig.REST]
    events = []
    t = 0.0
    X_prev = X0
    use_t0 = use_interval = None
    for X, dur, th, ev in keys:
        n = max(int(round(dur * rate)), 1)
        s = _min_jerk(np.arange(1, n + 1) / n)
        rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([X_prev[:3, :3], X[:3, :3]])))(s).as_matrix()
        if ev == "use":
            use_t0 = t
        elif ev is not None:
            events.append((t, ev))
        if ev == "open" and use_t0 is not None and use_interval is None:
            use_interval = (use_t0, t)
        for k in range(n):
            Xk = np.eye(4)
            Xk[:3, :3] = rots[k]
            Xk[:3, 3] = X_prev[:3, 3] + s[k] * (X[:3, 3] - X_prev[:3, 3])
            t_all.append(t + (k + 1) * dt)
            X_all.append(Xk)
            th_all.append(th)
        t += n * dt
        X_prev = X
    return np.array(t_all), np.stack(X_all), th_all, events, use_interval


def _segments(th_all: list) -> tuple[tuple, np.ndarray]:
    """Segments over the sample indices of runs of equal therbligs (the block's while it is handled),
    and the segment index per sample."""
    from tbbf_planner.therbligs import Segment, Therblig

    segs, seg_idx = [], np.zeros(len(th_all), dtype=np.int64)
    start = 0
    for i in range(1, len(th_all) + 1):
        if i == len(th_all) or th_all[i] != th_all[start]:
            th = th_all[start]
            obj = "block" if th in (Therblig.GRASP, Therblig.TRANSPORT_LOADED, Therblig.RELEASE,
                                    Therblig.USE) else None
            seg_idx[start:i] = len(segs)
            segs.append(Segment(th, start, i, obj))
            start = i
    return tuple(segs), seg_idx


def pick_place_example(pick_xy=(0.5, -0.15), place_xy=(0.5, 0.15), *, carry_height: float = 0.22,
                       grasp_height: float = 0.06, move_time: float = 1.5, hold_time: float = 0.9,
                       rate: float = 100.0, distractor_xy=None, distractor_height: float = 0.12,
                       with_grasp: bool = True, repeat: int = 1, press_depth: float = 0.0,
                       press_time: float = 1.0) -> PickPlaceExample:
    """The example (module docstring). Positions in m, times in s.

    Args:
        pick_xy, place_xy: where the block starts and where it is put down.
        carry_height: TCP height while carrying; grasp_height: TCP height above the table at the grasp.
        move_time: s per straight move; hold_time: s the arm stays still at Grasp and Release.
        rate: Hz of the samples.
        distractor_xy, distractor_height: an optional distractor cylinder.
        with_grasp: False drops the gripper events (the hand goes through the motion without grasping).
        repeat: carry the block back and forth this many times (a longer task for benchmarks).
        press_depth: if > 0, a Use segment before the (first) release presses the block this far
            (m, TCP command) into the table and back, over ``press_time`` s (``use_interval``).

    Raises:
        RuntimeError: the path is not reachable.
    """
    from scipy.interpolate import CubicSpline

    from tbbf_planner.robot.kinematics import PandaKinematics
    from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

    scene = pick_place_scene(pick_xy, distractor_xy=distractor_xy, distractor_height=distractor_height)
    kin = PandaKinematics()
    keys = _keyframes(pick_xy, place_xy, carry_height=carry_height, grasp_height=grasp_height,
                      move_time=move_time, hold_time=hold_time, repeat=repeat, press_depth=press_depth,
                      press_time=press_time)
    t_arr, X_all, th_all, events, use_interval = _sample_path(keys, kin.fk(kin.q_nominal), rate)
    Q, ok = kin.ik_track(X_all, kin.q_nominal, posture_gain=0.02)
    if not ok.all():
        raise RuntimeError(f"example path not reachable at sample {int(np.argmin(ok))}")
    spl = CubicSpline(t_arr, Q, bc_type="clamped")
    dq, ddq = spl(t_arr, 1), spl(t_arr, 2)
    segs, seg_idx = _segments(th_all)
    evs = tuple(GripperEvent(float(te), ev, "block") for te, ev in events) if with_grasp else ()
    traj = TimedTrajectory(t_arr, Q, dq, ddq, seg_idx, segs, evs, {"source": "pick_place_example"})
    traj.validate()
    obj = scene.object("block")
    X_place = np.asarray(replace(obj, x=place_xy[0] if repeat % 2 else pick_xy[0],
                                 y=place_xy[1] if repeat % 2 else pick_xy[1]).X_WO)
    return PickPlaceExample(scene, traj, "block", np.asarray(obj.X_WO), X_place, use_interval)
