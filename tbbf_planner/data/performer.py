"""How a person guiding the arm performs a task script: the hand's motion, contact force and payload.

:class:`Performer` turns each step of a :class:`tbbf_planner.data.tasks.TaskSpec` script, with its frames'
normalised times ``tau`` in [0, 1), into a :class:`Piece`: the TCP poses X_WE, the force of the environment
on the tool and where it acts, the payload mass hanging on the hand and its centre of mass, and whether hand
tremor applies. It keeps a small world state (the hand pose, the held object and its grasp X_HE, the
objects' poses and their content) across steps. Human variation comes from the random generator it is
given: uneven speed (a random monotone time warp on a minimum-jerk profile), transport paths bent through
random lifted via points, grasps a few millimetres and degrees off the object's axis, and varying stroke
counts, amplitudes and forces. :mod:`tbbf_planner.data.generator` chains the pieces into a recording.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d

from tbbf_planner.data.tasks import Step, TaskSpec
from tbbf_planner.errors import TbbfError
from tbbf_planner.geometry import interpolate_pose, make_pose, pose_inv, rot_x, rot_y, rot_z
from tbbf_planner.therbligs import Therblig

if TYPE_CHECKING:
    from tbbf_planner.data.generator import GeneratorConfig
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.scene import ObjectSpec, Scene

__all__ = ["GenerationError", "Performer", "Piece", "smooth_noise"]

_USE_MOTIONS = {"strokes", "circles", "press", "tilt", "flip"}


class GenerationError(TbbfError, RuntimeError):
    """A demonstration could not be generated (e.g. no reachable layout was found)."""


# ----------------------------------------------------------------------------- time laws
def _min_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of ``s`` clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _warp(rng: np.random.Generator, strength: float = 0.35) -> Callable[[np.ndarray], np.ndarray]:
    """A random monotone map of [0, 1] onto itself: uneven human speed."""
    a = rng.uniform(-1, 1, 3)
    a *= strength / max(np.abs(a).sum(), 1e-9)

    def w(tau: np.ndarray) -> np.ndarray:
        k = np.arange(1, 4)[:, None]
        return tau + (a[:, None] * np.sin(np.pi * k * tau) / (np.pi * k)).sum(0)

    return w


def smooth_noise(rng: np.random.Generator, n: int, dims: int, sigma_frames: float, std: float) -> np.ndarray:
    """Band-limited Gaussian noise ``(n, dims)`` with the given standard deviation."""
    raw = rng.standard_normal((n + 8 * int(sigma_frames + 1), dims))
    f = gaussian_filter1d(raw, sigma_frames, axis=0, mode="wrap")[: n]
    f /= max(float(f.std()), 1e-12)
    return f * std


def _yaw_of(R: np.ndarray) -> float:
    """Heading of the x axis of ``R`` in the world xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


def _wrap(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


#: m, the Franka Hand's opening (stroke, datasheet): the fingers' inner faces when open
_HAND_OPENING = 0.08
#: share of a Grasp's descent over which the hand comes over the grasp point; the rest is straight down
_GRASP_ALIGN = 0.45

#: a scoop's phases (normalised times of its Use): its tilt all but complete (97 % by 0.20) as the quick descent
#: starts, which ends :data:`_SCOOP_GUARD` above the content, the guarded one on it; the force builds, holds, ends
_SCOOP_FAST = (0.20, 0.28)
_SCOOP_TOUCH = 0.40
_SCOOP_LOAD = (0.40, 0.50, 0.54, 0.60)  # force starts, is full, starts to fall, is gone
#: the spoon leaves slowly, :data:`_SCOOP_GUARD` up by the first, back at the Use's height by the second (7 cm
#: in 3 frames after the press made the retimed path ring 2-3 mm back into the sugar: 7-8 N, ceiling 4.5)
_SCOOP_LIFT = (0.68, 0.76)
#: m, a scoop's guarded approach: quickly to this above the content, then slowly onto it (minimum jerk from the
#: end of :data:`_SCOOP_FAST` to :data:`_SCOOP_TOUCH`: 0.5-0.9 s, 5-9 frames at 10 Hz, 2.5-4 cm/s at its fastest,
#: under 1 cm/s over its last 0.3 mm), as a careful person (or a robot's guarded move) nears a surface to press
_SCOOP_GUARD = 0.012


def _scoop_profile(tau: np.ndarray, drop: float = 0.08) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A scoop's motion at the Use's normalised times ``tau``, for a ``drop`` m descent onto the content:
    ``(over, down, load)``, each 0..1: ``over`` the share of the horizontal move over the dip's place (made
    during the quick descent), ``down`` the share of the descent (:data:`_SCOOP_FAST` quickly down to
    :data:`_SCOOP_GUARD` above the surface, then the guarded descent onto it by :data:`_SCOOP_TOUCH`; back
    up the same way, :data:`_SCOOP_LIFT`), ``load`` the share of the scoop's force (it builds only once the spoon rests
    on the content, as a stamp's press, :data:`_SCOOP_LOAD`) and ``rest`` the share of the hand's vertical
    tremor the content takes while the spoon rests on it (from :data:`_SCOOP_TOUCH` to the lift)."""
    f0, f1 = _SCOOP_FAST
    guard = min(_SCOOP_GUARD / max(drop, 1e-6), 1.0)
    l0, l1, l2, l3 = _SCOOP_LOAD
    over = _min_jerk((tau - f0) / (f1 - f0))
    down = (1 - guard) * over + guard * _min_jerk((tau - f1) / (_SCOOP_TOUCH - f1))
    u0, u1 = _SCOOP_LIFT
    down = down * (1 - guard * _min_jerk((tau - l3) / (u0 - l3)) - (1 - guard) * _min_jerk((tau - u0) / (u1 - u0)))
    rise = np.clip((tau - l0) / (l1 - l0), 0.0, 1.0) * np.clip((l3 - tau) / (l3 - l2), 0.0, 1.0)
    load = np.sin(0.5 * np.pi * rise) ** 2
    rest = np.clip((tau - _SCOOP_TOUCH) / 0.02 + 1.0, 0.0, 1.0) * np.clip((l3 - tau) / 0.02 + 1.0, 0.0, 1.0)
    return over, down, load, rest


# ----------------------------------------------------------------------------- the performer
@dataclass
class _World:
    """What the performer knows between steps: the hand pose, the held object and its grasp (E in the
    object's frame H = O), every object's pose and where it started, and each container's content, kg."""

    X_WE: np.ndarray
    held: str | None
    X_HE: np.ndarray | None
    poses: dict[str, np.ndarray]
    origin: dict[str, np.ndarray]
    content: dict[str, float]


@dataclass
class Piece:
    """The sampled motion of one step over its frames."""

    X_WE: np.ndarray  # (k, 4, 4)
    f_contact_W: np.ndarray  # (k, 3) force of the environment on the tool
    p_contact_W: np.ndarray  # (k, 3)
    payload: np.ndarray  # (k,) kg hanging on the hand
    p_com_W: np.ndarray  # (k, 3) payload centre of mass
    tremor: bool
    #: (k,) 0..1, the share of the hand's vertical tremor taken by a surface the tool rests on (a spoon
    #: pressed on the sugar does not tremble through it); None for none
    rests: np.ndarray | None = None


class Performer:
    """Performs a task script step by step from the hand pose ``home`` (also where a Transport to no
    object goes), in ``scene``'s layout; ``specs`` are the task objects by name, ``rng`` the only source
    of randomness. ``grasp_log`` records each grasp's offset and yaw error."""

    def __init__(self, task: TaskSpec, specs: Mapping[str, ObjectSpec], scene: Scene, kin: PandaKinematics,
                 cfg: GeneratorConfig, rng: np.random.Generator, home: np.ndarray) -> None:
        self.task, self.specs, self.kin, self.cfg, self.rng = task, specs, kin, cfg, rng
        self.home = home
        self.psi_ref = _yaw_of(kin.fk(kin.q_nominal)[:3, :3])
        poses = {o.spec.name: o.X_WO.copy() for o in scene.objects}
        self.grasp_log: dict[str, dict] = {}
        self.world = _World(X_WE=home.copy(), held=None, X_HE=None, poses=poses,
                            origin={k: v.copy() for k, v in poses.items()}, content={})
        self._resting = False  # the held object still rests on a surface (from the Grasp to a loaded lift)
        self._pending_for: Step | None = None  # the step a Transport aimed at (its start pose is prepared)
        self._turn_joints: tuple[np.ndarray, np.ndarray] | None = None  # a flip's joints at both ends
        self._scoop_corner = 0  # the held object's corner a scoop goes into the content with
        self._released = False  # the hand has just opened around an object it put down
        for name in task.object_names:
            self.world.content[name] = 0.0
        # content a held container starts with: the largest running sum of what its Use steps pour out
        holder = None
        running: dict[str, float] = {}
        for st in task.steps:
            if st.therblig is Therblig.GRASP:
                holder = st.obj
            if st.therblig is Therblig.USE and holder is not None:
                running[holder] = running.get(holder, 0.0) + float(st.params.get("mass_out", 0.0))
                self.world.content[holder] = max(self.world.content[holder], running[holder])

    # -- geometry helpers
    def height(self, name: str) -> float:
        return float(self.specs[name].height)

    def X_WS(self, name: str) -> np.ndarray:
        """Top-surface frame of an object (its current pose, raised by its height)."""
        X = self.world.poses[name].copy()
        X[:3, 3] += X[:3, 2] * self.height(name)
        return X

    def _nearest_yaw(self, build: Callable[[float], np.ndarray], candidates: Sequence[float]) -> np.ndarray:
        """Among equivalent hand headings, the one a person would take: the least wrist turn from the
        current heading, within a comfortable window around the arm's natural heading."""
        now = _yaw_of(self.world.X_WE[:3, :3])
        poses = [build(c) for c in candidates]
        off_ref = [abs(_wrap(_yaw_of(X[:3, :3]) - self.psi_ref)) for X in poses]
        ok = [i for i, o in enumerate(off_ref) if o <= 1.9]
        if not ok:
            return poses[int(np.argmin(off_ref))]
        return poses[min(ok, key=lambda i: abs(_wrap(_yaw_of(poses[i][:3, :3]) - now)))]

    def payload_mass(self) -> float:
        h = self.world.held
        return 0.0 if h is None else float(self.specs[h].mass) + self.world.content.get(h, 0.0)

    def p_com(self, X_WE: np.ndarray) -> np.ndarray:
        """Payload COM positions ``(k, 3)`` for hand poses ``(k, 4, 4)``."""
        h = self.world.held
        if h is None:
            return X_WE[:, :3, 3].copy()
        X_WH = X_WE @ pose_inv(self.world.X_HE)
        return X_WH[:, :3, 3] + X_WH[:, :3, 2] * (0.5 * self.height(h))

    # -- start poses
    def grasp_pose(self, name: str) -> np.ndarray:
        g = self.task.grasps[name]
        X_WO = self.world.poses[name]
        off = self.rng.normal(0.0, self.cfg.grasp_offset_std, 2)
        dyaw = self.rng.normal(0.0, self.cfg.grasp_yaw_std)

        def build(c: float) -> np.ndarray:
            if g.x == 0.0 and g.tilt == 0.0:  # a centred, top-down grasp
                return X_WO @ make_pose(rot_z(c) @ rot_x(math.pi), (off[0], off[1], g.z))
            # along the hand's x axis (turning with the yaw), leaning about the finger axis
            return X_WO @ make_pose(rot_z(c) @ rot_x(math.pi) @ rot_y(g.tilt),
                                    (off[0] + g.x * math.cos(c), off[1] + g.x * math.sin(c), g.z))

        if g.symmetry < 0.1:  # rotationally symmetric: any yaw, take the hand's natural heading
            X = build(0.0)
            X[:3, :3] = rot_z(self.psi_ref + dyaw) @ rot_x(math.pi)
        else:
            cands = [g.yaw + dyaw + k * g.symmetry for k in range(-4, 5)]
            X = self._nearest_yaw(build, cands)
            if g.tilt != 0.0:  # a leaning grasp: take a heading from which the arm reaches it (and above it)
                while cands:
                    above = X.copy()
                    above[2, 3] += 0.09
                    if all(self.kin.ik(Y, self.kin.q_nominal).ok for Y in (X, above)):
                        break
                    cands = [c for c in cands if np.abs(build(c) - X).max() > 1e-9]
                    X = self._nearest_yaw(build, cands) if cands else X
        X = self._centred_between_fingers(name, X)
        self.grasp_log[name] = {"offset_xy": off.tolist(), "yaw_error": float(dyaw)}
        return X

    def _centred_between_fingers(self, name: str, X: np.ndarray) -> np.ndarray:
        """The grasp pose ``X`` with its offset along the closing line (the hand's y axis) from the object's
        axis cut to half the fingers' clearance: the open fingers (:data:`_HAND_OPENING`) come down either
        side of the object and do not land on it (a 7-cm sponge leaves 5 mm a side)."""
        spec, X_WO = self.specs[name], self.world.poses[name]
        y = X[:3, 1]
        if spec.shape == "box":
            width = float(np.abs(X_WO[:3, :3].T @ y) @ np.asarray(spec.size, dtype=float))
        else:
            width = 2.0 * float(spec.size[0])
        c = X_WO[:3, 3] + X_WO[:3, 2] * float((X[:3, 3] - X_WO[:3, 3]) @ X_WO[:3, 2])  # the axis at the grasp height
        along = float((X[:3, 3] - c) @ y)
        room = max(0.5 * (0.5 * (_HAND_OPENING - width)), 0.0)
        X = X.copy()
        X[:3, 3] -= (along - float(np.clip(along, -room, room))) * y
        return X

    def start_pose(self, step: Step) -> np.ndarray:
        """Where the hand must be when ``step`` begins (for transports to aim at)."""
        P = step.params
        approach = 0.09
        if step.motion == "grasp":
            self._pending_grasp = self.grasp_pose(step.obj)
            X = self._pending_grasp.copy()
            X[2, 3] += approach
            return X
        if step.motion == "release":
            self._pending_place = self.place_pose(step)
            X = self._pending_place.copy()
            X[2, 3] += 0.06
            return X
        if step.motion in ("strokes", "circles", "press"):
            self._pending_use = self.contact_path_base(step)
            X = self._pending_use.copy()
            X[2, 3] += 0.05
            return X
        if step.motion in ("tilt", "flip"):
            X_WS = self.X_WS(step.obj)
            X_HE = self.world.X_HE

            def build(c: float) -> np.ndarray:
                return X_WS @ make_pose(rot_z(c), (P.get("dx", 0.0), P.get("dy", 0.0), P["height"])) @ X_HE

            # a person turns the held object the way the arm can follow: the least wrist turn among the
            # headings from which the full rotation is reachable
            angle = float(P["angle"])
            cands = list(np.linspace(-math.pi, math.pi, 24, endpoint=False))
            if step.motion == "flip":
                self._turn_joints = None  # not the joints of an earlier flip if no heading works here
            for _ in range(len(cands)):
                X = self._nearest_yaw(build, cands)
                tilted = self.turned(step, X, angle)
                if step.motion == "flip":
                    # the turn swings the object about the TCP: hold the hand where the turned object's
                    # centre comes over its place (dx, dy) on the target
                    h = self.world.held
                    X_WH = tilted @ pose_inv(X_HE)
                    centre = X_WH[:3, 3] + X_WH[:3, 2] * (0.5 * self.height(h))
                    goal = X_WS[:3, 3] + X_WS[:3, :3] @ np.array([P.get("dx", 0.0), P.get("dy", 0.0), 0.0])
                    X = X.copy()
                    X[:2, 3] += goal[:2] - centre[:2]
                    tilted = self.turned(step, X, angle)
                scoop = "scoop_force" in P
                if scoop:  # the held object's scoop corner, turned, comes down over the place (dx, dy)
                    self._scoop_corner = self._scoop_corner_at(tilted)
                    X = self._over_place(X, tilted, X_WS, P, point=self._scoop_point)
                    tilted = self.turned(step, X, angle)
                if P.get("pour_over"):  # the turned object's pour point over the place (dx, dy)
                    X = self._over_place(X, tilted, X_WS, P, point=self._pour_point)
                    tilted = self.turned(step, X, angle)
                checks = [X, self.turned(step, X, 0.5 * angle), tilted]
                if scoop:  # the dip itself: the lowest edge down on the content's surface
                    deep = tilted.copy()
                    deep[2, 3] += X_WS[2, 3] - self._lowest_point(tilted)
                    checks.append(deep)
                if step.motion == "flip":  # the Release that follows lowers the turned object onto the target
                    lowered = tilted.copy()
                    lowered[2, 3] += X_WS[2, 3] - self._lowest_point(tilted)
                    checks.append(lowered)
                sols = []
                q_prev = self.kin.q_nominal
                for Y in checks:
                    r = self.kin.ik(Y, q_prev, restarts=0 if sols else 8)
                    if not r.ok:
                        break
                    sols.append(r.q)
                    q_prev = r.q
                if len(sols) == len(checks):
                    # a large turn is made by the wrist joints: interpolate joints between the two ends
                    self._turn_joints = (sols[0], sols[2])
                    break
                c_used = min(cands, key=lambda c: np.abs(build(c) - X).max())
                cands.remove(c_used)
            self._pending_use = X
            return X.copy()
        raise AssertionError(step.motion)

    @staticmethod
    def turned(step: Step, X_WE: np.ndarray, angle: float) -> np.ndarray:
        """The hand pose turned by ``angle`` about one of its own axes through the TCP: x for tilting
        (pouring, spoon tilting), y - the finger axis - for flipping (a large turn about x would bring
        the hand's body, which runs along y, down into the table at the Release)."""
        if step.motion == "flip":
            return X_WE @ make_pose(rot_y(angle))
        return X_WE @ make_pose(rot_x(angle))

    def contact_path_base(self, step: Step) -> np.ndarray:
        """Hand pose with the tool's bottom at the stroke centre on the target surface."""
        P = step.params
        X_WS = self.X_WS(step.obj)
        ang = float(P.get("angle", 0.0)) + float(P.get("tool_yaw", 0.0))
        X_HE = self.world.X_HE

        def build(c: float) -> np.ndarray:
            p = (P.get("cx", P.get("dx", 0.0)), P.get("cy", P.get("dy", 0.0)), 0.0)
            return X_WS @ make_pose(rot_z(ang + c), p) @ X_HE

        return self._nearest_yaw(build, [0.0, math.pi])

    def _corners_W(self, X_WE: np.ndarray) -> np.ndarray:
        """``(8, 3)`` world positions of the held object's bounding-box corners when the hand is at ``X_WE``."""
        spec = self.specs[self.world.held]
        X_WH = X_WE @ pose_inv(self.world.X_HE)
        sx, sy, sz = (spec.size if spec.shape == "box" else (2 * spec.size[0], 2 * spec.size[0], spec.size[1]))
        corners = np.array([[x, y, z, 1.0] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0, sz)])
        return (corners @ X_WH.T)[:, :3]

    def _lowest_point(self, X_WE: np.ndarray) -> float:
        """World height of the held object's lowest corner when the hand is at ``X_WE``."""
        return float(self._corners_W(X_WE)[:, 2].min())

    def _scoop_corner_at(self, X_WE: np.ndarray) -> int:
        """The corner (index in :meth:`_corners_W`) a held spoon scoops with, the hand at ``X_WE``: its lowest; of
        a level lowest edge (within 1 mm) the one farthest from the robot's base: an end goes into the content,
        the hand at the spoon's middle stays beside the container (over it, the fingers went into the bowl)."""
        C = self._corners_W(X_WE)
        low = np.flatnonzero(C[:, 2] <= C[:, 2].min() + 1e-3)
        return int(low[np.argmax(np.linalg.norm(C[low, :2], axis=1))] if low.size > 1 else low[0])

    def _scoop_point(self, X_WE: np.ndarray) -> np.ndarray:
        """(3,) the scoop corner (:meth:`_scoop_corner_at`, chosen with the scoop's start pose) at ``X_WE``."""
        return self._corners_W(X_WE)[self._scoop_corner]

    def _pour_point(self, X_WE: np.ndarray) -> np.ndarray:
        """(3,) where the held object's content leaves it when the hand is at ``X_WE``: the middle of the two
        lowest corners of its bounding box's top face (a tilted box's lowest top edge; the judge's
        :func:`tbbf_planner.sim.effects.pour_point` for a box)."""
        top = self._corners_W(X_WE)[1::2]  # the corners at the top face (z = height)
        return top[np.argsort(top[:, 2])[:2]].mean(axis=0)

    def _over_place(self, X: np.ndarray, X_deep: np.ndarray, X_WS: np.ndarray, P: Mapping,
                    point: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """``X`` moved horizontally so that ``point`` (:meth:`_scoop_point`, :meth:`_pour_point`) of the held
        object at the hand pose ``X_deep`` (``X`` turned) comes over the place ``(dx, dy)`` of the top ``X_WS``."""
        goal = X_WS[:3, 3] + X_WS[:3, :3] @ np.array([P.get("dx", 0.0), P.get("dy", 0.0), 0.0])
        X = X.copy()
        X[:2, 3] += goal[:2] - point(X_deep)[:2]
        return X

    def place_pose(self, step: Step) -> np.ndarray:
        P = step.params
        held = self.world.held
        X_HE = self.world.X_HE
        if P.get("at_origin"):
            X_WH = self.world.origin[held].copy()
        elif P.get("keep_orientation"):
            X_WH = self.world.X_WE @ pose_inv(X_HE)
            X_WS = self.X_WS(step.obj)
            X_WH[2, 3] += X_WS[2, 3] - self._lowest_point(self.world.X_WE)
        else:
            X_WS = self.X_WS(step.obj)

            def build(c: float) -> np.ndarray:
                return X_WS @ make_pose(rot_z(P.get("dyaw", 0.0) + c), (P.get("dx", 0.0), P.get("dy", 0.0), 0.0)) @ X_HE

            X_WE = self._nearest_yaw(build, [0.0, math.pi])
            X_WH = X_WE @ pose_inv(X_HE)
        self._pending_held_place = X_WH
        return X_WH @ X_HE

    # -- pieces
    def piece(self, step: Step, tau: np.ndarray, after: Sequence[Step]) -> Piece:
        """The motion of ``step`` at normalised times ``tau`` (its frames); ``after`` are the steps that
        follow it (a Transport aims at the start pose of the next Grasp, Release or Use among them)."""
        w = self.world
        k = tau.size
        zeros = np.zeros((k, 3))
        motion = step.motion
        if motion in ("hold", "hover"):
            X = np.repeat(w.X_WE[None], k, 0)
            if motion == "hover" and k:
                drift = np.cumsum(smooth_noise(self.rng, k, 3, 3.0, 0.0015), 0) * 0.3
                X[:, :3, 3] += drift
            return self._finish(X, zeros, X[:, :3, 3], tremor=(motion == "hover"), support=self._support_now())
        if motion == "transport":
            if step.obj is None:
                target = self.home
            else:
                nxt_step = self._next_defining(after)
                target = self.start_pose(nxt_step)
                self._pending_for = nxt_step
            return self._transport(tau, target, loaded=w.held is not None)
        if self._pending_for is not step:  # not aimed at by a transport: prepare here
            self.start_pose(step)
        self._pending_for = None
        if motion == "grasp":
            return self._grasp(step, tau)
        if motion == "release":
            return self._release(step, tau)
        return self._use(step, tau)

    def _next_defining(self, after: Sequence[Step]) -> Step:
        for st in after:
            if st.motion in _USE_MOTIONS or st.motion in ("grasp", "release"):
                return st
        raise GenerationError("a transport is not followed by a step it can aim at", field="steps")

    def _support_now(self) -> float:
        return 1.0 if self._resting else 0.0

    def _finish(self, X: np.ndarray, f_c: np.ndarray, p_c: np.ndarray, *, tremor: bool,
                support: float | np.ndarray) -> Piece:
        """The piece of hand poses ``X`` with contact force ``f_c`` at ``p_c``; ``support`` (0..1 per frame)
        is the share of the payload's weight a surface carries. The hand ends at ``X[-1]``."""
        k = X.shape[0]
        sup = np.broadcast_to(np.asarray(support, dtype=float), (k,))
        m = self.payload_mass() * (1.0 - sup)
        if k:
            self.world.X_WE = X[-1].copy()
        return Piece(X, f_c, p_c, m, self.p_com(X), tremor)

    def _transport(self, tau: np.ndarray, target: np.ndarray, *, loaded: bool) -> Piece:
        X0 = self.world.X_WE
        p0, p1 = X0[:3, 3], target[:3, 3]
        lift = self.rng.uniform(0.05, 0.13)
        top = max(p0[2], p1[2]) + lift
        lateral = np.r_[self.rng.normal(0, 0.05, 2), 0.0]
        c1 = np.r_[p0[:2] + 0.25 * (p1[:2] - p0[:2]), top] + 0.5 * lateral
        if self._released:  # the fingers still surround the object just put down: leave it straight up
            c1[:2] = p0[:2]
            self._released = False
        c2 = np.r_[p1[:2] + 0.25 * (p0[:2] - p1[:2]), top] + lateral
        s = _min_jerk(_warp(self.rng)(tau))
        b = ((1 - s) ** 3)[:, None] * p0 + (3 * (1 - s) ** 2 * s)[:, None] * c1 + \
            (3 * (1 - s) * s ** 2)[:, None] * c2 + (s ** 3)[:, None] * p1
        X = interpolate_pose(X0, target, s)
        X[:, :3, 3] = b
        support = np.zeros(tau.size)
        if loaded and self._resting:
            support = np.clip(1.0 - tau / 0.12, 0.0, 1.0)  # the lift takes the weight off the table
        self._resting = False if loaded else self._resting
        return self._finish(X, np.zeros((tau.size, 3)), b, tremor=True, support=support)

    def _grasp(self, step: Step, tau: np.ndarray) -> Piece:
        X_grasp = self._pending_grasp
        X0 = self.world.X_WE
        s = _min_jerk(_warp(self.rng, 0.2)(np.clip(tau / 0.55, 0, 1)))
        X = interpolate_pose(X0, X_grasp, s)
        # the hand comes over the grasp point in the first part of the descent and then straight down: the
        # open fingers pass either side of the object (a hesitation before it may have drifted the hand)
        s_xy = _min_jerk(np.clip(s / _GRASP_ALIGN, 0, 1))
        X[:, :2, 3] = (1 - s_xy)[:, None] * X0[:2, 3] + s_xy[:, None] * X_grasp[:2, 3]
        # closing fingers squeeze unevenly: a small transient along the finger axis (E y)
        squeeze = np.exp(-(((tau - 0.7) / 0.07) ** 2)) * self.rng.uniform(0.3, 1.0)
        f = (X[:, :3, 1] * squeeze[:, None])
        out = self._finish(X, f, X[:, :3, 3], tremor=True, support=1.0)
        w = self.world
        w.held = step.obj
        w.X_HE = pose_inv(w.poses[step.obj]) @ X_grasp
        self._resting = True
        return out

    def _release(self, step: Step, tau: np.ndarray) -> Piece:
        X_place = self._pending_place
        X0 = self.world.X_WE
        s = _min_jerk(_warp(self.rng, 0.2)(np.clip(tau / 0.6, 0, 1)))
        X = interpolate_pose(X0, X_place, s)
        support = np.clip((tau - 0.45) / 0.2, 0.0, 1.0)
        out = self._finish(X, np.zeros((tau.size, 3)), X[:, :3, 3], tremor=True, support=support)
        w = self.world
        w.poses[w.held] = self._pending_held_place
        w.held, w.X_HE = None, None
        self._resting = False
        self._released = True
        return out

    def _pour_and_scoop(self, step: Step, tau: np.ndarray, X: np.ndarray, X_base: np.ndarray, angle: float,
                        ramp: np.ndarray, fvar: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The hand path ``X`` of a turn (``X_base`` turned by ``angle * ramp``) moved, in place, for a pour
        over a place (``pour_over``: the pour point over ``(dx, dy)`` at the full turn, the hand following
        the turn) or a scoop (``scoop_force``: the turned object's scoop corner over ``(dx, dy)`` and down
        onto the content, :func:`_scoop_profile`); ``(normal force (k,), rests (k,) or None)``."""
        P = step.params
        Fn, rests = np.zeros(tau.size), None
        if P.get("pour_over"):
            X_full = self.turned(step, X_base, angle)
            shift = self._over_place(X_base, X_full, self.X_WS(step.obj), P, point=self._pour_point)
            X[:, :2, 3] += ramp[:, None] * (shift[:2, 3] - X_base[:2, 3])[None]
        if "scoop_force" in P:
            X_WS = self.X_WS(step.obj)
            X_deep = self.turned(step, X_base, angle)
            shift = self._over_place(X_base, X_deep, X_WS, P, point=self._scoop_point)[:3, 3] - X_base[:3, 3]
            shift[2] = X_WS[2, 3] - self._lowest_point(X_deep) - float(P.get("scoop_depth", 0.0))
            over, dip, load, rests = _scoop_profile(tau, -float(shift[2]))
            X[:, :2, 3] += over[:, None] * shift[:2]
            # the content yields under the force: the spoon sinks into it by ``scoop_sink`` at the nominal force
            X[:, 2, 3] += dip * shift[2] - float(P.get("scoop_sink", 0.0)) * load * fvar
            Fn = float(P["scoop_force"]) * load * fvar
        return Fn, rests

    def _use(self, step: Step, tau: np.ndarray) -> Piece:
        P = step.params
        rng = self.rng
        k = tau.size
        X_base = self._pending_use
        env = np.clip((tau - 0.1) / 0.08, 0, 1) * np.clip((0.9 - tau) / 0.08, 0, 1)
        approach = 0.05 * (1 - _min_jerk(np.clip((tau - 0.0) / 0.12, 0, 1))) + \
            0.05 * _min_jerk(np.clip((tau - 0.88) / 0.12, 0, 1))
        phase = np.clip((tau - 0.12) / 0.76, 0, 1)
        fvar = 1.0 + smooth_noise(rng, k, 1, 4.0, 0.12)[:, 0] if k else np.ones(0)
        X = np.repeat(X_base[None], k, 0)
        R_S = self.X_WS(step.obj)[:3, :3]
        motion = step.motion
        if motion in ("strokes", "circles"):
            n = float(P.get("cycles", 4)) * rng.uniform(0.85, 1.15)
            ang = float(P.get("angle", 0.0))
            d_along = R_S @ np.array([math.cos(ang), math.sin(ang), 0.0])
            d_side = R_S @ np.array([-math.sin(ang), math.cos(ang), 0.0])
            if motion == "strokes":
                amp = float(P["amp"]) * rng.uniform(0.85, 1.15)
                u = 0.5 * amp * np.sin(2 * np.pi * n * phase)
                v = float(P.get("advance", 0.0)) * (phase - 0.5)
            else:
                r = float(P["radius"]) * rng.uniform(0.85, 1.15)
                u = r * np.cos(2 * np.pi * n * phase) - r + float(P.get("advance", 0.0)) * (phase - 0.5)
                v = r * np.sin(2 * np.pi * n * phase)
            lift = np.zeros(k)
            if P.get("lift_return"):  # each return an arch 15 mm high, level at its ends; the force builds
                c = np.cos(2 * np.pi * n * phase)  # and is let off with the brush down, over a quarter of the
                lift = 0.015 * np.clip(-c, 0, 1) ** 2  # forward stroke each (no jump between 10-Hz frames)
                env = env * np.sin(0.5 * np.pi * np.clip(c / math.cos(0.25 * np.pi), 0, 1)) ** 2
            depth = float(P.get("depth", 0.0)) * phase + float(P.get("sink", 0.0)) * env * fvar  # the tool's give
            X[:, :3, 3] += u[:, None] * d_along + v[:, None] * d_side
            X[:, 2, 3] += approach + lift - depth
            Fn = float(P["force"]) * env * fvar
        elif motion == "press":
            presses = int(P.get("presses", 1))
            hold = float(P.get("hold", 0.3))
            cyc = (phase * presses) % 1.0
            bump = np.clip(1 - np.abs(cyc - 0.5) / (0.5 * max(hold, 0.05) + 0.15), 0, 1)
            bump = np.sin(0.5 * np.pi * bump) ** 2
            if P.get("stiff"):
                # a stiff tool (a rubber stamp): the hand lowers the tool the last 2 cm and comes to rest
                # on the surface, the force then builds (over ``ramp`` of a press cycle) while the rubber
                # compresses by ``compression`` m at the full force, is held, and released before the lift
                ramp = float(P.get("ramp", 0.12))
                c_touch = max(0.5 - 0.5 * hold - ramp, 0.1)
                # down to 3 mm above the surface quickly, then slowly onto it (and the same way back)
                u = np.clip(np.minimum(cyc, 1 - cyc) / c_touch, 0, 1)
                lower = 0.85 * _min_jerk(np.clip(u / 0.55, 0, 1)) + 0.15 * _min_jerk(np.clip((u - 0.45) / 0.55, 0, 1))
                load = (np.sin(0.5 * np.pi * np.clip((cyc - c_touch) / ramp, 0, 1)) *
                        np.sin(0.5 * np.pi * np.clip((1 - c_touch - cyc) / ramp, 0, 1))) ** 2
                X[:, 2, 3] += approach + 0.02 * (1 - lower) - float(P.get("compression", 0.002)) * load
                Fn = float(P["force"]) * load * fvar
            else:  # a compliant press (a brick into mortar): the force builds over the last 2 cm; the hand
                # comes down to 2 cm above the surface and leaves from there (it does not touch it before
                # or after the press)
                X[:, 2, 3] += np.maximum(approach, 0.02 * (1 - bump))
                Fn = float(P["force"]) * env * bump * fvar
        else:  # tilt / flip
            angle = float(P["angle"]) * rng.uniform(0.9, 1.1)
            scoop = "scoop_force" in P  # its tilt is complete before it comes down onto the content
            ramp = _min_jerk(np.clip((tau - 0.1) / (0.12 if scoop else 0.3 if motion == "tilt" else 0.6), 0, 1))
            if motion == "tilt":
                ramp = ramp * (1 - _min_jerk(np.clip((tau - 0.65) / 0.3, 0, 1)))
            if motion == "flip" and self._turn_joints is not None:
                q_a, q_b = self._turn_joints
                q_path = q_a[None] + (q_b - q_a)[None] * ramp[:, None]
                X = self.kin.fk_batch(q_path)
                X[:, :3, 3] = X_base[:3, 3]  # keep the TCP in place, the wrist does the turn
            else:
                for i in range(k):
                    X[i] = self.turned(step, X_base, angle * ramp[i])
            Fn, rests = self._pour_and_scoop(step, tau, X, X_base, angle, ramp, fvar)
        # payload handed over during the Use (poured out or scooped up)
        m_out = float(P.get("mass_out", 0.0))
        held = self.world.held
        m0 = self.payload_mass()
        if motion == "tilt" and "scoop_force" in P:  # scooped up in the content, carried out with the spoon
            transfer = np.clip((tau - _SCOOP_TOUCH) / (_SCOOP_LIFT[0] - _SCOOP_TOUCH), 0, 1) * m_out
        else:
            transfer = np.clip((tau - 0.3) / 0.3, 0, 1) * m_out
        p_c = (X @ pose_inv(self.world.X_HE))[:, :3, 3] if held else X[:, :3, 3]
        vel = np.gradient(p_c, axis=0) if k > 1 else np.zeros((k, 3))
        vt = vel - (vel @ R_S[:, 2])[:, None] * R_S[:, 2]
        speed = np.linalg.norm(vt, axis=1, keepdims=True)
        t_dir = np.where(speed > 1e-6, vt / np.maximum(speed, 1e-12), 0.0)
        mu = float(P.get("mu", 0.0))
        f = Fn[:, None] * R_S[:, 2] - mu * Fn[:, None] * t_dir
        out = self._finish(X, f, p_c, tremor=True, support=0.0)
        if motion in ("tilt", "flip") or P.get("rests"):  # a stroke with ``rests``: its surface takes the tremor
            out.rests = rests if motion in ("tilt", "flip") else env  # (vertical) where the tool presses on it
        out.payload = np.maximum(m0 - transfer, 0.0)
        if held:
            self.world.content[held] = max(self.world.content.get(held, 0.0) - m_out, 0.0)
        return out

