"""Expert demonstrations that look like kinesthetic teaching on a real Panda.

For a task script (:mod:`tbbf_planner.data.tasks`), a scenario (``sim``: task objects only,
``com``: plus 3-6 distractors) and a seed, :func:`generate_demonstration` lays out a scene, renders
the camera image, and "performs" the script the way a person guiding the arm would:

* each step's duration is drawn from its range and scaled by a per-demonstration pace, so segment
  lengths vary by tens of percent; optional Delay steps (hesitations) come and go;
* speed is uneven within a step (a random monotone time warp on a minimum-jerk profile), transport
  paths bend through random lifted via points (varying approach directions), grasps land a few
  millimetres and degrees off the object's axis, and hand tremor is a band-limited perturbation of
  the Cartesian target (never during Rest, when nobody holds the arm);
* the joint trajectory is inverse kinematics of that Cartesian path, warm-started frame to frame, so
  the stored TCP pose is FK(q) to solver precision and joint limits hold; joint speeds are the
  derivative of the spline through q, with encoder-level noise;
* the wrist wrench is physics of the script: the held payload's weight (and the change when content
  is poured out or scooped up, or when a surface takes over the weight at Grasp/Release), the
  payload's inertia, and during Use the normal force profile and Coulomb friction against the
  tool's sliding direction, referred to the TCP and expressed in the TCP frame; plus sensor noise
  and a slow random-walk drift;
* the objects a person picks up may differ between demonstrations: with
  ``GeneratorConfig.payload_mass_range = (lo, hi)`` the mass of every object the script grasps is drawn
  per demonstration, log-uniformly over [lo, hi] kg (the segmentation training set uses 20 g - 1.5 kg:
  ``tbbf data generate --payload-mass-range 0.02 1.5``), so a held object's weight is no reliable sign
  of holding (a 20 g payload is below the wrist sensor's drift) and a segmenter must read the motion
  and its context; the drawn masses are the scene's masses. The default, None, keeps the task
  library's masses (a task's one-shot demonstration for the planner is of the task's own objects);
* ground-truth labels come from the step boundaries, with an annotator's jitter of a few frames at
  each boundary; after the script the arm rests until 60 s (Rest padding).

Everything random flows from one ``numpy.random.Generator`` seeded from ``(seed, task, index)``,
so a dataset is identical whatever the number of worker processes.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from tbbf_planner.demo import NUM_FEATURES, Demonstration
from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.geometry import make_pose, pose_inv, poses_to_pos_rvec, rot_x, rot_y, rot_z
from tbbf_planner.therbligs import Therblig
from tbbf_planner.data.tasks import TASKS, Step, TaskSpec, get_task, task_objects

__all__ = ["GeneratorConfig", "generate_demonstration", "generate_dataset", "GenerationError", "top_down_reachable"]

logger = logging.getLogger(__name__)

#: 2: grasped objects' masses can be randomised (``payload_mass_range``); the default output is unchanged.
#: 3: novel tasks made physically doable (training tasks unchanged): the foam-block flip turns about the
#: finger axis from a leaning grasp, stamping presses are stiff (the stamp rests on the surface before the
#: force builds), the scrubbing brush stays on a larger plate, the spoon's grasp keeps the fingertips
#: above the table.
#: 4: plate scrubbing with a wet brush (friction 0.3 against the plate's 0.8, Drake's combination 0.44;
#: the demonstration's wrench mu 0.45 instead of 0.7); every other task unchanged.
GENERATOR_VERSION = 4
GRAVITY = 9.81
_USE_MOTIONS = {"strokes", "circles", "press", "tilt", "flip"}


class GenerationError(TbbfError, RuntimeError):
    """A demonstration could not be generated (e.g. no reachable layout was found)."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Knobs of the demonstration generator (SI units)."""

    duration: float = 60.0
    rate_hz: float = 10.0
    label_jitter_frames: int = 2
    min_segment_frames: int = 4
    busy_fraction: tuple[float, float] = (0.7, 0.95)
    tremor_pos_std: float = 0.0008
    tremor_rot_std: float = 0.004
    grasp_offset_std: float = 0.003
    grasp_yaw_std: float = 0.05
    force_noise_std: float = 0.15
    torque_noise_std: float = 0.01
    force_drift_std: float = 0.6
    torque_drift_std: float = 0.04
    dq_noise_std: float = 0.003
    render_image: bool = True
    max_speed_fraction: float = 0.8
    posture_gain: float = 0.05
    max_layout_tries: int = 20
    #: (lo, hi) kg: the mass of each object the script grasps is drawn log-uniformly from this range per
    #: demonstration (from its own random stream, so layout, timing and motion do not change with it);
    #: None keeps the nominal masses of the task library.
    payload_mass_range: tuple[float, float] | None = None


# ----------------------------------------------------------------------------- time laws
def _min_jerk(s: np.ndarray) -> np.ndarray:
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


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, sigma_frames: float, std: float) -> np.ndarray:
    """Band-limited Gaussian noise ``(n, dims)`` with the given standard deviation."""
    raw = rng.standard_normal((n + 8 * int(sigma_frames + 1), dims))
    f = gaussian_filter1d(raw, sigma_frames, axis=0, mode="wrap")[: n]
    f /= max(float(f.std()), 1e-12)
    return f * std


def _yaw_of(R: np.ndarray) -> float:
    """Heading of the x axis of ``R`` in the world xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------- the performer
@dataclass
class _World:
    X_WE: np.ndarray
    held: str | None
    X_HE: np.ndarray | None
    poses: dict[str, np.ndarray]
    origin: dict[str, np.ndarray]
    content: dict[str, float]


@dataclass
class _Piece:
    """The sampled motion of one step over its frames."""

    X_WE: np.ndarray  # (k, 4, 4)
    f_contact_W: np.ndarray  # (k, 3) force of the environment on the tool
    p_contact_W: np.ndarray  # (k, 3)
    payload: np.ndarray  # (k,) kg hanging on the hand
    p_com_W: np.ndarray  # (k, 3) payload centre of mass
    tremor: bool


class _Performer:
    def __init__(self, task: TaskSpec, specs: dict, scene, kin, cfg: GeneratorConfig, rng: np.random.Generator):
        self.task, self.specs, self.kin, self.cfg, self.rng = task, specs, kin, cfg, rng
        self.psi_ref = _yaw_of(kin.fk(kin.q_nominal)[:3, :3])
        poses = {o.spec.name: o.X_WO.copy() for o in scene.objects}
        self.grasp_log: dict[str, dict] = {}
        self.world = _World(X_WE=np.eye(4), held=None, X_HE=None, poses=poses,
                            origin={k: v.copy() for k, v in poses.items()}, content={})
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
        self.grasp_log[name] = {"offset_xy": off.tolist(), "yaw_error": float(dyaw)}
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
                checks = [X, self.turned(step, X, 0.5 * angle), tilted]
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
            return X_WS @ make_pose(rot_z(ang + c), (P.get("cx", P.get("dx", 0.0)), P.get("cy", P.get("dy", 0.0)), 0.0)) @ X_HE

        return self._nearest_yaw(build, [0.0, math.pi])

    def _lowest_point(self, X_WE: np.ndarray) -> float:
        """World height of the held object's lowest corner when the hand is at ``X_WE``."""
        spec = self.specs[self.world.held]
        X_WH = X_WE @ pose_inv(self.world.X_HE)
        sx, sy, sz = (spec.size if spec.shape == "box" else (2 * spec.size[0], 2 * spec.size[0], spec.size[1]))
        corners = np.array([[x, y, z, 1.0] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0, sz)])
        return float((corners @ X_WH.T)[:, 2].min())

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
    def piece(self, step: Step, tau: np.ndarray, T: float, nxt: Step | None, after: list[Step]) -> _Piece:
        w = self.world
        k = tau.size
        zeros = np.zeros((k, 3))
        motion = step.motion
        if motion in ("hold", "hover"):
            X = np.repeat(w.X_WE[None], k, 0)
            if motion == "hover" and k:
                drift = np.cumsum(_smooth_noise(self.rng, k, 3, 3.0, 0.0015), 0) * 0.3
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
        if getattr(self, "_pending_for", None) is not step:  # not aimed at by a transport: prepare here
            self.start_pose(step)
        self._pending_for = None
        if motion == "grasp":
            return self._grasp(step, tau)
        if motion == "release":
            return self._release(step, tau)
        return self._use(step, tau, T)

    def _next_defining(self, after: list[Step]) -> Step:
        for st in after:
            if st.motion in _USE_MOTIONS or st.motion in ("grasp", "release"):
                return st
        raise GenerationError("a transport is not followed by a step it can aim at", field="steps")

    def _support_now(self) -> float:
        return 1.0 if getattr(self, "_resting", True) else 0.0

    def _finish(self, X, f_c, p_c, *, tremor: bool, support) -> _Piece:
        k = X.shape[0]
        sup = np.broadcast_to(np.asarray(support, dtype=float), (k,))
        m = self.payload_mass() * (1.0 - sup)
        if k:
            self.world.X_WE = X[-1].copy()
        return _Piece(X, f_c, p_c, m, self.p_com(X), tremor)

    def _transport(self, tau: np.ndarray, target: np.ndarray, *, loaded: bool) -> _Piece:
        X0 = self.world.X_WE
        p0, p1 = X0[:3, 3], target[:3, 3]
        lift = self.rng.uniform(0.05, 0.13)
        top = max(p0[2], p1[2]) + lift
        lateral = np.r_[self.rng.normal(0, 0.05, 2), 0.0]
        c1 = np.r_[p0[:2] + 0.25 * (p1[:2] - p0[:2]), top] + 0.5 * lateral
        c2 = np.r_[p1[:2] + 0.25 * (p0[:2] - p1[:2]), top] + lateral
        s = _min_jerk(_warp(self.rng)(tau))
        b = ((1 - s) ** 3)[:, None] * p0 + (3 * (1 - s) ** 2 * s)[:, None] * c1 + \
            (3 * (1 - s) * s ** 2)[:, None] * c2 + (s ** 3)[:, None] * p1
        from tbbf_planner.geometry import interpolate_pose

        X = interpolate_pose(X0, target, s)
        X[:, :3, 3] = b
        support = np.zeros(tau.size)
        if loaded and getattr(self, "_resting", False):
            support = np.clip(1.0 - tau / 0.12, 0.0, 1.0)  # the lift takes the weight off the table
        self._resting = False if loaded else self._resting
        return self._finish(X, np.zeros((tau.size, 3)), b, tremor=True, support=support)

    def _grasp(self, step: Step, tau: np.ndarray) -> _Piece:
        X_grasp = self._pending_grasp
        X0 = self.world.X_WE
        from tbbf_planner.geometry import interpolate_pose

        s = _min_jerk(_warp(self.rng, 0.2)(np.clip(tau / 0.55, 0, 1)))
        X = interpolate_pose(X0, X_grasp, s)
        # closing fingers squeeze unevenly: a small transient along the finger axis (E y)
        squeeze = np.exp(-(((tau - 0.7) / 0.07) ** 2)) * self.rng.uniform(0.3, 1.0)
        f = (X[:, :3, 1] * squeeze[:, None])
        out = self._finish(X, f, X[:, :3, 3], tremor=True, support=1.0)
        w = self.world
        w.held = step.obj
        w.X_HE = pose_inv(w.poses[step.obj]) @ X_grasp
        self._resting = True
        return out

    def _release(self, step: Step, tau: np.ndarray) -> _Piece:
        X_place = self._pending_place
        X0 = self.world.X_WE
        from tbbf_planner.geometry import interpolate_pose

        s = _min_jerk(_warp(self.rng, 0.2)(np.clip(tau / 0.6, 0, 1)))
        X = interpolate_pose(X0, X_place, s)
        support = np.clip((tau - 0.45) / 0.2, 0.0, 1.0)
        out = self._finish(X, np.zeros((tau.size, 3)), X[:, :3, 3], tremor=True, support=support)
        w = self.world
        w.poses[w.held] = self._pending_held_place
        w.held, w.X_HE = None, None
        self._resting = False
        return out

    def _use(self, step: Step, tau: np.ndarray, T: float) -> _Piece:
        P = step.params
        rng = self.rng
        k = tau.size
        X_base = self._pending_use
        env = np.clip((tau - 0.1) / 0.08, 0, 1) * np.clip((0.9 - tau) / 0.08, 0, 1)
        approach = 0.05 * (1 - _min_jerk(np.clip((tau - 0.0) / 0.12, 0, 1))) + \
            0.05 * _min_jerk(np.clip((tau - 0.88) / 0.12, 0, 1))
        phase = np.clip((tau - 0.12) / 0.76, 0, 1)
        fvar = 1.0 + _smooth_noise(rng, k, 1, 4.0, 0.12)[:, 0] if k else np.ones(0)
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
            if P.get("lift_return"):
                du = np.gradient(u) if k > 1 else np.zeros(k)
                lift = 0.015 * np.clip(-du / (np.abs(du).max() + 1e-12) * 3, 0, 1)
                env = env * (lift < 0.003)
            depth = float(P.get("depth", 0.0)) * phase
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
            else:  # a compliant press (a brick into mortar): the force builds over the last 2 cm
                X[:, 2, 3] += approach + 0.02 * (1 - bump) * _min_jerk(env)
                Fn = float(P["force"]) * env * bump * fvar
        else:  # tilt / flip
            angle = float(P["angle"]) * rng.uniform(0.9, 1.1)
            ramp = _min_jerk(np.clip((tau - 0.1) / (0.3 if motion == "tilt" else 0.6), 0, 1))
            if motion == "tilt":
                ramp = ramp * (1 - _min_jerk(np.clip((tau - 0.65) / 0.3, 0, 1)))
            if motion == "flip" and getattr(self, "_turn_joints", None) is not None:
                q_a, q_b = self._turn_joints
                q_path = q_a[None] + (q_b - q_a)[None] * ramp[:, None]
                X = self.kin.fk_batch(q_path)
                X[:, :3, 3] = X_base[:3, 3]  # keep the TCP in place, the wrist does the turn
            else:
                for i in range(k):
                    X[i] = self.turned(step, X_base, angle * ramp[i])
            Fn = np.zeros(k)
            if "scoop_force" in P:  # scooping drags the spoon through the sugar
                dip = np.exp(-(((tau - 0.35) / 0.1) ** 2))
                X[:, 2, 3] -= 0.04 * dip
                Fn = float(P["scoop_force"]) * dip * fvar
        # payload handed over during the Use (poured out or scooped up)
        m_out = float(P.get("mass_out", 0.0))
        held = self.world.held
        m0 = self.payload_mass()
        transfer = np.clip((tau - 0.3) / 0.3, 0, 1) * m_out
        p_c = (X @ pose_inv(self.world.X_HE))[:, :3, 3] if held else X[:, :3, 3]
        vel = np.gradient(p_c, axis=0) if k > 1 else np.zeros((k, 3))
        vt = vel - (vel @ R_S[:, 2])[:, None] * R_S[:, 2]
        speed = np.linalg.norm(vt, axis=1, keepdims=True)
        t_dir = np.where(speed > 1e-6, vt / np.maximum(speed, 1e-12), 0.0)
        mu = float(P.get("mu", 0.0))
        f = Fn[:, None] * R_S[:, 2] - mu * Fn[:, None] * t_dir
        out = self._finish(X, f, p_c, tremor=True, support=0.0)
        out.payload = np.maximum(m0 - transfer, 0.0)
        if held:
            self.world.content[held] = max(self.world.content.get(held, 0.0) - m_out, 0.0)
        return out


# ----------------------------------------------------------------------------- public API
def _frame_times(cfg: GeneratorConfig) -> np.ndarray:
    n = int(round(cfg.duration * cfg.rate_hz))
    return np.arange(n) / cfg.rate_hz


def _timeline(task: TaskSpec, cfg: GeneratorConfig, rng: np.random.Generator) -> list[tuple[Step, float]]:
    steps = [s for s in task.steps if s.optional <= 0 or rng.random() >= s.optional]
    # two identical therbligs in a row (a skipped step between them) would merge: drop the second Delay
    durs = [rng.uniform(*s.duration) for s in steps]
    # the person's pace: the whole script takes a random share of the recording, the rest is Rest padding
    target = rng.uniform(*cfg.busy_fraction) * cfg.duration
    durs = [d * target / sum(durs) for d in durs]
    durs[-1] += cfg.duration - sum(durs)  # Rest padding until the end of the recording
    return list(zip(steps, durs))


def _jitter_labels(bounds: np.ndarray, n: int, cfg: GeneratorConfig, rng: np.random.Generator) -> np.ndarray:
    """Frame boundaries between segments, each moved by up to ``label_jitter_frames`` (annotator)."""
    b = bounds.copy()
    J, m = cfg.label_jitter_frames, cfg.min_segment_frames
    for i in range(1, len(b) - 1):
        lo, hi = b[i - 1] + m, b[i + 1] - m
        if lo <= hi:
            b[i] = int(np.clip(b[i] + rng.integers(-J, J + 1), lo, hi))
    return b


def top_down_reachable(kin) -> Callable:
    """A layout check ``(spec, x, y, yaw) -> bool``: the hand reaches the object's top from above,
    tool pointing down, both 12 cm above it and 2 cm above it (IK from the nominal posture)."""

    def reachable(obj_spec, x, y, yaw) -> bool:
        h = obj_spec.height
        for dz in (h + 0.12, h + 0.02):
            target = make_pose(rot_z(yaw) @ rot_x(math.pi), (x, y, dz))
            if not kin.ik(target, kin.q_nominal).ok:
                return False
        return True

    return reachable


def _randomised_masses(objs: tuple, spec: TaskSpec, cfg: GeneratorConfig, key: tuple[int, int, int]) -> tuple:
    """``objs`` with the mass of every object the script grasps drawn log-uniformly from
    ``cfg.payload_mass_range`` (unchanged when it is None). The draw has its own random stream seeded
    from ``key`` = (seed, task id, index), so the rest of the demonstration is the same with or without it."""
    if cfg.payload_mass_range is None:
        return tuple(objs)
    lo, hi = (float(v) for v in cfg.payload_mass_range)
    if not 0.0 < lo <= hi:
        raise ValidationError(f"payload_mass_range {cfg.payload_mass_range}", field="payload_mass_range",
                              expected="0 < lo <= hi kg, or None")
    mrng = np.random.default_rng(np.random.SeedSequence([*key, 2]))
    out = []
    for o in objs:
        u = mrng.uniform(math.log(lo), math.log(hi))  # drawn for every object: the stream stays aligned
        out.append(replace(o, mass=float(math.exp(u))) if o.name in spec.grasps else o)
    return tuple(out)


def generate_demonstration(task: str | TaskSpec, scenario: str = "sim", seed: int = 0, *,
                           index: int = 0, config: GeneratorConfig | None = None, kin=None) -> Demonstration:
    """Generate one demonstration of ``task`` in a random ``scenario`` layout.

    Args:
        task: a task name of :data:`tbbf_planner.data.tasks.TASKS` or a spec.
        scenario: ``"sim"`` (task objects only) or ``"com"`` (plus 3-6 distractors).
        seed: the base seed; with ``index`` it fixes every random choice.
        index: the demonstration's index within a dataset.
        config: generator knobs.
        kin: a :class:`tbbf_planner.robot.PandaKinematics` to reuse (built when None).
    """
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.scene import sample_layout

    spec = get_task(task) if isinstance(task, str) else task
    if scenario not in ("sim", "com"):
        raise ValidationError(f"unknown scenario {scenario!r}", field="scenario", expected="'sim' or 'com'")
    cfg = config or GeneratorConfig()
    kin = kin or PandaKinematics()
    task_id = list(TASKS).index(spec.name) if spec.name in TASKS else 99
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), task_id, int(index)]))
    objs = _randomised_masses(task_objects(spec), spec, cfg, (int(seed), task_id, int(index)))
    specs = {o.name: o for o in objs}

    reachable = top_down_reachable(kin)
    last_err: Exception | None = None
    for attempt in range(cfg.max_layout_tries):
        try:
            scene = sample_layout(objs, scenario, rng, reachable=reachable)
            return _perform(spec, scenario, scene, specs, kin, cfg, rng, seed, index, attempt)
        except GenerationError as exc:
            last_err = exc
            logger.debug("task %s seed %s index %s: attempt %d failed: %s", spec.name, seed, index, attempt, exc)
    raise GenerationError(f"no feasible demonstration after {cfg.max_layout_tries} layouts ({last_err})",
                          field=f"task {spec.name}")


def _perform(spec, scenario, scene, specs, kin, cfg, rng, seed, index, attempt) -> Demonstration:
    t = _frame_times(cfg)
    n = t.size
    timeline = _timeline(spec, cfg, rng)
    perf = _Performer(spec, specs, scene, kin, cfg, rng)
    q_home = np.clip(kin.q_nominal + rng.normal(0, 0.04, 7), kin.lower + 0.1, kin.upper - 0.1)
    perf.home = kin.fk(q_home)
    perf.world.X_WE = perf.home.copy()
    perf._resting = False
    starts = np.cumsum([0.0] + [d for _, d in timeline])
    bounds = np.searchsorted(t, starts[:-1], side="left").tolist() + [n]
    pieces: list[_Piece] = []
    steps_only = [s for s, _ in timeline]
    for i, (step, dur) in enumerate(timeline):
        frames = t[bounds[i]:bounds[i + 1]]
        tau = (frames - starts[i]) / dur
        pieces.append(perf.piece(step, tau, dur, steps_only[i + 1] if i + 1 < len(steps_only) else None,
                                 steps_only[i + 1:]))
    X = np.concatenate([p.X_WE for p in pieces])
    tremor_mask = np.concatenate([np.full(p.X_WE.shape[0], p.tremor) for p in pieces]).astype(float)
    tremor_mask = gaussian_filter1d(tremor_mask, 1.5)
    dp = _smooth_noise(rng, n, 3, 1.2, cfg.tremor_pos_std) * tremor_mask[:, None]
    dr = _smooth_noise(rng, n, 3, 1.2, cfg.tremor_rot_std) * tremor_mask[:, None]
    from scipy.spatial.transform import Rotation

    X_cmd = X.copy()
    X_cmd[:, :3, 3] += dp
    X_cmd[:, :3, :3] = Rotation.from_rotvec(dr).as_matrix() @ X[:, :3, :3]
    Q, ok = kin.ik_track(X_cmd, q_home, posture_gain=cfg.posture_gain, stop_on_failure=True)
    ok = np.asarray(ok, dtype=bool)
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise GenerationError("inverse kinematics failed along the path", frame=bad)
    speed = np.abs(np.diff(Q, axis=0)) * cfg.rate_hz
    too_fast = speed > cfg.max_speed_fraction * kin.limits.dq_max
    if too_fast.any():  # nobody guides a Panda that fast (a near-singular passage): another layout
        i, j = (int(v) for v in np.argwhere(too_fast)[0])
        raise GenerationError(f"joint {j + 1} would move at {speed[i, j]:.2f} rad/s", frame=i)
    X_fk = kin.fk_batch(Q)
    p_WE, rvec = poses_to_pos_rvec(X_fk)
    spline = CubicSpline(t, Q, axis=0)
    dQ = spline(t, 1) + rng.normal(0, cfg.dq_noise_std, Q.shape)

    # wrench on the hand at the TCP, world frame -> TCP frame, plus sensor drift and noise
    m = np.concatenate([p.payload for p in pieces])
    p_com = np.concatenate([p.p_com_W for p in pieces])
    f_c = np.concatenate([p.f_contact_W for p in pieces])
    p_c = np.concatenate([p.p_contact_W for p in pieces])
    acc = np.gradient(np.gradient(gaussian_filter1d(p_com, 1.0, axis=0), axis=0), axis=0) * cfg.rate_hz ** 2
    f_payload = m[:, None] * (np.array([0.0, 0.0, -GRAVITY]) - acc)
    f_W = f_payload + f_c
    tau_W = np.cross(p_com - p_WE, f_payload) + np.cross(p_c - p_WE, f_c)
    R_WE = X_fk[:, :3, :3]
    f_E = np.einsum("nji,nj->ni", R_WE, f_W)
    tau_E = np.einsum("nji,nj->ni", R_WE, tau_W)
    drift_f = np.cumsum(rng.standard_normal((n, 3)), 0)
    drift_f = gaussian_filter1d(drift_f, 20, axis=0)
    drift_f *= cfg.force_drift_std / max(float(np.abs(drift_f).max()), 1e-9)
    drift_t = gaussian_filter1d(np.cumsum(rng.standard_normal((n, 3)), 0), 20, axis=0)
    drift_t *= cfg.torque_drift_std / max(float(np.abs(drift_t).max()), 1e-9)
    f_E += drift_f + rng.normal(0, cfg.force_noise_std, (n, 3))
    tau_E += drift_t + rng.normal(0, cfg.torque_noise_std, (n, 3))

    states = np.empty((n, NUM_FEATURES))
    states[:, 0:7], states[:, 7:14] = Q, dQ
    states[:, 14:17], states[:, 17:20] = p_WE, rvec
    states[:, 20:23], states[:, 23:26] = f_E, tau_E

    # labels: merge consecutive equal therbligs, jitter the boundaries
    seg_th, seg_obj, seg_b = [], [], [0]
    for i, (step, _) in enumerate(timeline):
        if seg_th and seg_th[-1] == step.therblig:
            seg_b[-1] = bounds[i + 1]
            continue
        seg_th.append(step.therblig)
        seg_obj.append(step.obj)
        seg_b.append(bounds[i + 1])
    seg_b = [b for b in seg_b]
    jb = _jitter_labels(np.array(seg_b), n, cfg, rng)
    labels = np.empty(n, dtype=np.int64)
    seg_meta = []
    for th, obj, a, b in zip(seg_th, seg_obj, jb[:-1], jb[1:]):
        labels[a:b] = int(th)
        seg_meta.append({"therblig": th.code, "start": int(a), "stop": int(b), "object": obj})

    image = None
    if cfg.render_image:
        from tbbf_planner.data.render import render

        image = render(scene, rng=rng).rgb
    meta = {
        "task": spec.name,
        "scenario": scenario,
        "seed": int(seed),
        "index": int(index),
        "layout_attempt": int(attempt),
        "generator_version": GENERATOR_VERSION,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "segments": seg_meta,
        "steps": [{"therblig": s.therblig.code, "object": s.obj, "motion": s.motion,
                   "start_s": float(starts[i]), "stop_s": float(starts[i + 1])} for i, (s, _) in enumerate(timeline)],
        "grasps": perf.grasp_log,
        "final_poses": {k: v.tolist() for k, v in perf.world.poses.items()},
        "task_objects": list(spec.object_names),
    }
    demo = Demonstration(states=states, t=t, labels=labels, image=image, scene=scene.to_dict(), meta=meta)
    return demo.validate()


def _worker(args):
    task, scenario, seed, index, out_dir, cfg, overwrite = args
    path = Path(out_dir) / f"{task}_{scenario}_s{seed}_{index:03d}.npz"
    if path.exists() and not overwrite:
        return str(path), "kept"
    demo = generate_demonstration(task, scenario, seed, index=index, config=cfg, kin=_kin_cached())
    demo.save(path, overwrite=True)
    return str(path), "made"


_KIN = None


def _kin_cached():
    global _KIN
    if _KIN is None:
        from tbbf_planner.robot import PandaKinematics

        _KIN = PandaKinematics()
    return _KIN


def generate_dataset(tasks: Sequence[str], scenario: str, n: int, seed: int, out_dir: str | Path, *,
                     workers: int | None = None, config: GeneratorConfig | None = None, overwrite: bool = False,
                     progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Generate ``n`` demonstrations per task into ``out_dir`` (files that exist are kept: resumable)."""
    for t in tasks:
        get_task(t)
    cfg = config or GeneratorConfig()
    jobs = [(t, scenario, seed, i, str(out_dir), cfg, overwrite) for t in tasks for i in range(n)]
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    paths: list[Path] = []
    if workers <= 1:
        for j, job in enumerate(jobs):
            paths.append(Path(_worker(job)[0]))
            if progress:
                progress(j + 1, len(jobs))
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for j, (p, _) in enumerate(ex.map(_worker, jobs, chunksize=2)):
                paths.append(Path(p))
                if progress:
                    progress(j + 1, len(jobs))
    return paths
