"""A generic state machine (the paper's SM + ST row): pick, use, place back, by inverse kinematics
through its own waypoints, driven by the perceived object poses.

The states follow the problem's therblig segments (the sequence the harness hands every method), each
state's motion the machine's own, with fixed durations:

* **Rest / Delay** (1 s): hold.
* **Transport Empty** to a tool (3 s): up to the travel height, across, down to the approach pose 10 cm
  above the grasp pose. The grasp pose is generic: top-down, the hand's x axis along the longer side of
  the tool's perceived footprint (the fingers close across the narrow one; of the two headings, the one
  nearer the start pose's), the TCP :data:`FINGER_DEPTH` below the tool's top.
* **Grasp** (2 s): descend to the grasp pose, hold; the gripper closes.
* **Transport Loaded** to a target (3 s): up, across, down to the hover pose of the Use primitive; to the
  held tool itself: to the approach pose above where it was picked.
* **Use** (the primitive's duration): the task's primitive (table below) about the target's perceived
  centre, the tool's bottom (from the grasp) at :data:`PRESS_DEPTH` below the target's top while in
  contact, pressing with the primitive's force (the contact wrench the force loop is fed).
* **Release** (2 s): descend to where the tool was picked (2 mm higher), hold; the gripper opens.
* **Transport Empty** to no object (3 s): up, across, back to the start pose.

The primitive per task, parameters fixed in advance (not read from the demonstration or the task
library's script):

===================  ==========  ==================================================================
task                 primitive   parameters
===================  ==========  ==================================================================
paper_stamping       press       hover 5 cm, 3 s (descend 35 %, hold 30 %, rise 35 %), 20 N
plate_scrubbing      circle      radius 3 cm, 3 circles, 8 s, 15 N
board_rolling        stroke      +-6 cm along the target's longer side, 2 strokes, 8 s, 20 N
spoon_tilting        tilt        8 cm over the target's top, 0.6 rad about the hand's x axis, 4 s
foam_block_flipping  tilt        8 cm over the target's top, 0.6 rad about the hand's x axis, 4 s
===================  ==========  ==================================================================

Knots: the plan's knots of each segment (:mod:`tbbf_planner.baselines.common`), spread evenly over the
state's duration, which gives their times. A waypoint IK cannot reach within the keyframe tolerance, or
only by jumping to another IK branch, is a failed plan naming its segment.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from tbbf_planner.baselines.common import (BaselineOutcome, failed_segments, failure_message, follow_by_ik,
                                           knot_path, worst)
from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Therblig

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["PRIMITIVES", "Primitive", "TASK_PRIMITIVES", "plan_sm"]

#: m, how far below the tool's top the TCP grasps it
FINGER_DEPTH = 0.02
#: m, the approach pose above a grasp or place pose
APPROACH = 0.10
#: m, the least height of the TCP while travelling between places
TRAVEL_Z = 0.20
#: m, how far below the target's top the tool's bottom is commanded while in contact
PRESS_DEPTH = 0.003
#: s, the durations of the states other than Use
DURATIONS = {"hold": 1.0, "transport": 3.0, "approach": 2.0}
#: intermediate IK poses between two knots (for continuity; only the knots become the path)
SUBSAMPLES = 4


@dataclass(frozen=True)
class Primitive:
    """A Use primitive: its kind (``press``, ``stroke``, ``circle``, ``tilt``), duration (s), contact force
    (N; 0: no contact), hover height (m over the contact height, or over the target's top for ``tilt``),
    size (m: stroke half-length, circle radius; rad: tilt angle) and cycles."""

    kind: str
    duration: float
    force: float
    hover: float
    size: float = 0.0
    cycles: int = 1


PRIMITIVES = {
    "press": Primitive("press", 3.0, 20.0, 0.05),
    "circle": Primitive("circle", 8.0, 15.0, 0.05, size=0.03, cycles=3),
    "stroke": Primitive("stroke", 8.0, 20.0, 0.05, size=0.06, cycles=2),
    "tilt": Primitive("tilt", 4.0, 0.0, 0.08, size=0.6),
}
TASK_PRIMITIVES = {"paper_stamping": "press", "plate_scrubbing": "circle", "board_rolling": "stroke",
                   "spoon_tilting": "tilt", "foam_block_flipping": "tilt"}

PoseFn = Callable[[float], np.ndarray]


def _smooth(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _top_down(yaw: float) -> np.ndarray:
    """The hand pointing down with its x axis at heading ``yaw``."""
    return _rz(yaw) @ np.diag([1.0, -1.0, -1.0])


def _pose(R: np.ndarray, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.asarray(p, float)
    return X


def _slerp(Ra: np.ndarray, Rb: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rv = Rotation.from_matrix(Ra.T @ Rb).as_rotvec()
    return Ra @ Rotation.from_rotvec(s * rv).as_matrix()


def _transport(A: np.ndarray, B: np.ndarray) -> PoseFn:
    """Up from ``A`` to the travel height, across, down to ``B`` (by path length, smoothstep in time); the
    orientation turns along the middle leg."""
    z = max(A[2, 3], B[2, 3], TRAVEL_Z)
    pts = [A[:3, 3], np.r_[A[:2, 3], z], np.r_[B[:2, 3], z], B[:3, 3]]
    lens = np.array([np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])])
    cum = np.r_[0.0, np.cumsum(lens)]

    def f(u: float) -> np.ndarray:
        if cum[-1] <= 1e-9:
            return _pose(_slerp(A[:3, :3], B[:3, :3], _smooth(u)), B[:3, 3])
        d = _smooth(u) * cum[-1]
        i = int(min(np.searchsorted(cum, d, side="right") - 1, 2))
        w = 0.0 if lens[i] <= 1e-12 else (d - cum[i]) / lens[i]
        p = (1 - w) * pts[i] + w * pts[i + 1]
        s = 0.0 if i == 0 else (1.0 if i == 2 else w)
        return _pose(_slerp(A[:3, :3], B[:3, :3], s), p)
    return f


def _line(A: np.ndarray, B: np.ndarray, until: float = 0.6) -> PoseFn:
    """Straight from ``A`` to ``B`` over the first ``until`` of the state, then hold."""
    def f(u: float) -> np.ndarray:
        s = _smooth(u / until)
        return _pose(_slerp(A[:3, :3], B[:3, :3], s), (1 - s) * A[:3, 3] + s * B[:3, 3])
    return f


def _use(prim: Primitive, R: np.ndarray, c: np.ndarray, z_contact: float, yaw_long: float
         ) -> tuple[PoseFn, Callable[[float], float]]:
    """The primitive's pose ``f(u)`` and contact force ``F(u)`` (N, upwards on the hand) about centre ``c``."""
    axis = np.array([math.cos(yaw_long), math.sin(yaw_long)])
    if prim.kind == "tilt":
        from scipy.spatial.transform import Rotation

        z = z_contact + prim.hover

        def tilt(u: float) -> np.ndarray:
            a = prim.size * (_smooth(u / 0.3) if u < 0.5 else _smooth((1.0 - u) / 0.3))
            return _pose(R @ Rotation.from_rotvec([a, 0.0, 0.0]).as_matrix(), np.r_[c, z])
        return tilt, lambda u: 0.0

    def offset(v: float) -> np.ndarray:  # v in [0, 1]: the in-contact motion
        if prim.kind == "circle":
            a = 2 * math.pi * prim.cycles * v
            return prim.size * np.array([math.cos(a) - 1.0, math.sin(a)])
        if prim.kind == "stroke":
            return prim.size * math.sin(2 * math.pi * prim.cycles * v) * axis
        return np.zeros(2)
    down, up = (0.35, 0.65) if prim.kind == "press" else (0.15, 0.85)

    def f(u: float) -> np.ndarray:
        if u <= down:
            h = prim.hover * (1.0 - _smooth(u / down))
            return _pose(R, np.r_[c + offset(0.0), z_contact + h])
        if u >= up:
            h = prim.hover * _smooth((u - up) / (1.0 - up))
            return _pose(R, np.r_[c + offset(1.0), z_contact + h])
        return _pose(R, np.r_[c + offset(_smooth((u - down) / (up - down))), z_contact])

    def force(u: float) -> float:
        lo, hi = down * 0.9, up + 0.1 * (1.0 - up)
        return prim.force if lo <= u <= hi else 0.0
    return f, force


class _World:
    """The perceived objects: their footprints, tops and generic grasp poses."""

    def __init__(self, problem: TransferProblem, yaw0: float) -> None:
        self.specs = {o.name: o.spec for o in problem.scene.objects}
        self.X = {k: np.asarray(v, float) for k, v in problem.X_WO_new.items()}
        self.yaw0 = yaw0

    def _pts(self, name: str) -> np.ndarray:
        if name not in self.specs or name not in self.X:
            raise ValidationError(f"no perceived pose or shape of {name!r}", field="X_WO_new",
                                  expected="every object a segment acts on")
        X = self.X[name]
        return self.specs[name].hull_points_O() @ X[:3, :3].T + X[:3, 3]

    def top(self, name: str) -> float:
        return float(self._pts(name)[:, 2].max())

    def bottom(self, name: str) -> float:
        return float(self._pts(name)[:, 2].min())

    def centre(self, name: str) -> np.ndarray:
        """The centre of the footprint's bounding rectangle in the object's own frame, in W (x, y)."""
        self._pts(name)
        pts = self.specs[name].hull_points_O()
        c_O = 0.5 * (pts.min(0) + pts.max(0))
        X = self.X[name]
        return (X[:3, :3] @ c_O + X[:3, 3])[:2]

    def long_yaw(self, name: str) -> float:
        """The heading of the longer side of the footprint, of the two the one nearer the start hand's."""
        pts = self.specs[name].hull_points_O()
        ext = pts.max(0) - pts.min(0)
        X = self.X[name]
        yaw = math.atan2(X[1, 0], X[0, 0]) + (0.0 if ext[0] >= ext[1] else math.pi / 2)
        alts = [yaw, yaw + math.pi]
        return min(alts, key=lambda a: abs((a - self.yaw0 + math.pi) % (2 * math.pi) - math.pi))

    def grasp(self, name: str) -> np.ndarray:
        top, bot = self.top(name), self.bottom(name)
        z = max(top - FINGER_DEPTH, 0.5 * (top + bot))
        return _pose(_top_down(self.long_yaw(name)), np.r_[self.centre(name), z])


@dataclass
class _State:
    """A state of the machine: its duration (s), pose ``f(u)`` and contact force ``force(u)`` for ``u``
    in [0, 1]."""

    duration: float
    f: PoseFn
    force: Callable[[float], float] = lambda u: 0.0


def _up(X: np.ndarray, dz: float) -> np.ndarray:
    Y = X.copy()
    Y[2, 3] += dz
    return Y


def _states(problem: TransferProblem, X0: np.ndarray, prim: Primitive) -> list[_State]:
    """The machine's states, one per segment of ``problem``, from the start pose ``X0``: one branch per
    therblig (see the module docstring)."""
    w = _World(problem, math.atan2(X0[1, 0], X0[0, 0]))
    cur, held, X_grasp, d_tool = X0.copy(), None, None, 0.0
    out: list[_State] = []
    segs = problem.segments
    for i, s in enumerate(segs):
        th = s.therblig
        if th in (Therblig.REST, Therblig.DELAY):
            c = cur.copy()
            out.append(_State(DURATIONS["hold"], lambda u, c=c: c))
            continue
        if th is Therblig.TRANSPORT_EMPTY:
            goal = X0 if s.obj is None else _up(w.grasp(s.obj), APPROACH)
            out.append(_State(DURATIONS["transport"], _transport(cur, goal)))
            cur = goal
            continue
        if th is Therblig.GRASP:
            G = w.grasp(s.obj)
            out.append(_State(DURATIONS["approach"], _line(cur, G)))
            held, X_grasp, d_tool, cur = s.obj, G, G[2, 3] - w.bottom(s.obj), G
            continue
        if th is Therblig.RELEASE:
            P = _up(X_grasp if X_grasp is not None else cur, 0.002)
            out.append(_State(DURATIONS["approach"], _line(cur, P)))
            held, cur = None, P
            continue
        R = cur[:3, :3] if X_grasp is None else X_grasp[:3, :3]
        if th is Therblig.TRANSPORT_LOADED:
            if s.obj is not None and s.obj == held and X_grasp is not None:
                goal = _up(X_grasp, APPROACH)
            else:
                f, _ = _use(prim, R, w.centre(s.obj), w.top(s.obj) + d_tool - PRESS_DEPTH, w.long_yaw(s.obj))
                goal = f(0.0)
            out.append(_State(DURATIONS["transport"], _transport(cur, goal)))
            cur = goal
            continue
        if th is Therblig.USE:
            f, force = _use(prim, R, w.centre(s.obj), w.top(s.obj) + d_tool - PRESS_DEPTH, w.long_yaw(s.obj))
            out.append(_State(prim.duration, f, force))
            cur = f(1.0)
            continue
        raise ValidationError(f"therblig {th.code} has no state in the machine", field="segments", frame=s.start,
                              therblig=th.code, expected="R, TE, D, G, U, TL, RL")
    return out


def _knot_u(n: int, first: bool) -> np.ndarray:
    """Where in its state each of a segment's ``n`` knots lies: evenly up to the state's end (the first
    segment's from its start)."""
    if first:
        return np.linspace(0.0, 1.0, n) if n > 1 else np.array([1.0])
    return np.arange(1, n + 1) / n


def plan_sm(problem: TransferProblem, kin: PandaKinematics | None = None) -> BaselineOutcome:
    """The state machine's joint path for ``problem``.

    Raises:
        ValidationError: the problem's task has no primitive in :data:`TASK_PRIMITIVES`, or a segment
            acts on an object the scene does not have.
    """
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.retarget import build_plan

    t0 = time.perf_counter()
    task = problem.demo.meta.get("task")
    if task not in TASK_PRIMITIVES:
        raise ValidationError(f"no state-machine program for task {task!r}", field="task",
                              expected=f"one of {sorted(TASK_PRIMITIVES)}")
    prim = PRIMITIVES[TASK_PRIMITIVES[task]]
    kin = PandaKinematics(limits=problem.panda_limits()) if kin is None else kin
    plan = build_plan(problem)
    q0 = problem.demo.q[int(plan.frames[0])]
    states = _states(problem, kin.fk(q0), prim)
    X_dense, seg_rows, next_knot = [], [], []
    knot_rows, t_k, F = np.zeros(plan.n, int), np.zeros(plan.n), np.zeros(plan.n)
    t_start, u_prev = 0.0, 0.0
    for i, (st, ks) in enumerate(zip(states, plan.knot_segments)):
        us = _knot_u(ks.stop - ks.start, first=(i == 0))
        for k, u in zip(range(ks.start, ks.stop), us):
            a = 0.0 if (i == 0 and k == ks.start) else (u_prev if k > ks.start else 0.0)
            for v in np.linspace(a, u, SUBSAMPLES + 2)[1:-1] if k > 0 else []:
                X_dense.append(st.f(float(v)))
                seg_rows.append(i)
                next_knot.append(k)
            knot_rows[k] = len(X_dense)
            X_dense.append(st.f(float(u)))
            seg_rows.append(i)
            next_knot.append(k)
            t_k[k], F[k], u_prev = t_start + st.duration * u, st.force(float(u)), u
        t_start += st.duration
    fol = follow_by_ik(kin, np.array(X_dense), q0, position_tol=problem.tolerances.keyframe_position,
                       rotation_tol=problem.tolerances.keyframe_rotation)
    wrench = np.zeros((plan.n, 6))
    wrench[:, 2] = F
    path = knot_path(problem, plan, fol.q[knot_rows], "sm", t_knots=t_k, wrench_W=wrench,
                     extra_meta={"sm_primitive": prim.kind})
    failed = failed_segments(plan.knot_segments, np.array(seg_rows), fol, np.array(next_knot))
    stats = {"method": "sm", "primitive": prim.kind, "knots": plan.n, "duration_s": float(t_start),
             "plan_time_s": time.perf_counter() - t0, **worst(fol, knot_rows)}
    if failed:
        return BaselineOutcome("sm", False, path, failure_message("sm", failed), failed, stats)
    return BaselineOutcome("sm", True, path, f"sm: {prim.kind} primitive, {plan.n} knots followed by IK", [], stats)
