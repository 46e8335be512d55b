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

The layout is :func:`tbbf_planner.data.layouts.sample_layout`; the hand's motion, contact force and
payload in each step come from :class:`tbbf_planner.data.performer.Performer`. This module chains the
steps, turns the hand path into joints and the wrist wrench, labels the frames, and drives datasets
(:func:`generate_dataset`). Everything random flows from one ``numpy.random.Generator`` seeded from
``(seed, task, index)``, so a dataset is identical whatever the number of worker processes.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from tbbf_planner.data.layouts import Reachable, sample_layout
from tbbf_planner.data.performer import GenerationError, Performer, Piece, smooth_noise
from tbbf_planner.data.tasks import TASKS, Step, TaskSpec, get_task, task_objects
from tbbf_planner.demo import NUM_FEATURES, Demonstration
from tbbf_planner.errors import ValidationError
from tbbf_planner.geometry import make_pose, poses_to_pos_rvec, rot_x, rot_z

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.scene import ObjectSpec, Scene

__all__ = ["GeneratorConfig", "generate_demonstration", "generate_dataset", "GenerationError", "top_down_reachable"]

logger = logging.getLogger(__name__)


#: 2: grasped objects' masses can be randomised (``payload_mass_range``); the default output is unchanged.
#: 3: novel tasks made physically doable (training tasks unchanged): the foam-block flip turns about the
#: finger axis from a leaning grasp, stamping presses are stiff (the stamp rests on the surface before the
#: force builds), the scrubbing brush stays on a larger plate, the spoon's grasp keeps the fingertips
#: above the table.
#: 4: plate scrubbing with a wet brush (friction 0.3 against the plate's 0.8, Drake's combination 0.44;
#: the demonstration's wrench mu 0.45 instead of 0.7); every other task unchanged.
#: 5: spoon tilting's scoop goes down until the spoon's lowest point is at the sugar bowl's top (the
#: sugar's surface: ``scoop_depth`` 0), so the spoon touches the sugar (it stopped 1.5-2 cm above it);
#: every other task unchanged.
#: 6: demonstrations checked against their own simulated replays. Novel tasks: spoon tilting's scoop
#: completes its tilt first, brings the spoon's lowest edge over the sugar bowl's centre (it came down
#: 8 cm off the bowl's axis, beside the bowl), quickly to 3 mm above the sugar and slowly onto it, and
#: builds its force there (as the stamp's press); board rolling's pin lies across its strokes
#: (``tool_yaw`` pi/2: it rolls instead of sliding along its own axis), the two passes at cy = -/+5 cm.
#: Training tasks (small): tool pick-and-place puts the screwdriver and the pliers 4 cm either side of
#: the tray's axis (they overlapped on it); bricks gluing and cup pouring grasp the glue stick and the
#: cup 1.5 cm below their tops (1.5 cm higher than before: the hand's collision geometry reaches 2.3 cm
#: above the TCP); the compliant press (bricks gluing) stays 2 cm above the brick before and after
#: the press (it touched it twice more); a transport after a Release leaves straight up (the fingers
#: knocked the glue stick over). Every grasp: its offset along the fingers' closing line is cut to half
#: the open fingers' clearance either side of the object (a finger landed on the 7-cm sponge and tipped
#: it), and the hand comes over the grasp point in the first 45 % of its descent, then straight down (a
#: hesitation before the grasp drifted it up to 1.5 cm sideways). Every task: the tools' friction (scene
#: data only) matches the strokes' ``mu`` under Drake's combination (saw 0.31, glue 0.19, brush 0.36,
#: sponge 0.48).
#: 7: spoon tilting only (every other task's demonstrations bit-identical to version 6): the scoop is a
#: guarded approach - quickly to 12 mm above the sugar, then a slow minimum-jerk descent onto it (it came
#: down 7 cm within 3 frames, at 0.1-0.3 m/s at the touch, and struck the sugar in its own replay at
#: 28 N against a 1.9-4.5 N band) - and its force builds over 0.1 of the Use once the spoon rests there,
#: the spoon sinking 4 mm into the sugar at the full force (``scoop_sink``; the sugar bowl's
#: ``contact_modulus`` 0.2 MPa, granular content instead of the default 5 MPa solid) with no vertical
#: tremor through it; the sugar comes into the spoon between the touch and the lift; the pour over the mug
#: holds the spoon's pour point over the mug's centre (``pour_over``; it was where the spoon's frame at
#: dx = -3 cm put it, 26-41 mm from the axis of a 40-mm opening).
#: 8: spoon tilting only (every other task's demonstrations bit-identical to version 7, and the spoon's
#: demonstrations whose lowest edge was not level too): a spoon whose lowest edge lies level (its two end
#: corners within 1 mm) scoops with the end farther from the robot's base, not the edge's middle (which
#: put the hand holding the spoon's middle 2-3 cm above the 5.5-cm sugar bowl: the fingers went into it,
#: 34 N in simulation).
#: 9: crossbeam cutting, bricks gluing and tissue sweeping only (every other task's demonstrations
#: bit-identical to version 8): their strokes press the tool on a surface that takes the hand's vertical
#: tremor (``rests``; the glue stick, pressed 0.8 mm into its soft glue, trembled 0.8 mm up off the brick
#: in its replay); tissue sweeping's lifted-return strokes record their force only while the brush is down
#: (it built from the touch-down and was let off before the lift, instead of full force up to 3 mm above
#: the target); the saw, the glue stick, brick A and the brush have their own ``contact_modulus``.
#: 10: tissue sweeping only (every other task's demonstrations bit-identical to version 9): the brush's
#: return strokes lift it in an arch level at its ends (it jumped 15 mm within 0.07 s, between two
#: 10-Hz frames), its force builds and is let off over a quarter of each forward stroke with the hand
#: lowering by the bristles' give (``sink``), and its strokes are slower (3 and 2 cycles instead of 4
#: and 3): a plan sampled every 0.2 s could not follow a stroke's touch-down, press and lift.
GENERATOR_VERSION = 10
GRAVITY = 9.81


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
    #: the image's renderer: "drake" (the arm in view at the first state), "raycast", or None for
    #: tbbf_planner.data.render_drake.DEFAULT_RENDERER
    renderer: str | None = None
    max_speed_fraction: float = 0.8
    posture_gain: float = 0.05
    #: layouts drawn before a demonstration is given up (each a fresh draw from the same stream, so a
    #: demonstration found within fewer is the same whatever this is). Foam-block flipping among clutter
    #: fails the performer's inverse kinematics on most layouts: measured over seeds 5000-5011, a median of
    #: 4 failed layouts and at most 23 (2 of 12 past the former 20, which failed those trials at their
    #: demonstration); every other novel task at most 8
    max_layout_tries: int = 100
    #: (lo, hi) kg: the mass of each object the script grasps is drawn log-uniformly from this range per
    #: demonstration (from its own random stream, so layout, timing and motion do not change with it);
    #: None keeps the nominal masses of the task library.
    payload_mass_range: tuple[float, float] | None = None


# ----------------------------------------------------------------------------- the script's timing
def _frame_times(cfg: GeneratorConfig) -> np.ndarray:
    """The recording's frame times, s."""
    n = int(round(cfg.duration * cfg.rate_hz))
    return np.arange(n) / cfg.rate_hz


def _timeline(task: TaskSpec, cfg: GeneratorConfig, rng: np.random.Generator) -> list[tuple[Step, float]]:
    """The steps a person performs (optional ones skipped at random) with their durations, s; the last
    step (Rest) lasts until the end of the recording."""
    steps = [s for s in task.steps if s.optional <= 0 or rng.random() >= s.optional]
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


# ----------------------------------------------------------------------------- public API
def top_down_reachable(kin: PandaKinematics) -> Reachable:
    """A layout check ``(spec, x, y, yaw) -> bool``: the hand reaches the object's top from above,
    tool pointing down, both 12 cm above it and 2 cm above it (IK from the nominal posture)."""

    def reachable(obj_spec: ObjectSpec, x: float, y: float, yaw: float) -> bool:
        h = obj_spec.height
        for dz in (h + 0.12, h + 0.02):
            target = make_pose(rot_z(yaw) @ rot_x(math.pi), (x, y, dz))
            if not kin.ik(target, kin.q_nominal).ok:
                return False
        return True

    return reachable


def _randomised_masses(objs: Sequence[ObjectSpec], spec: TaskSpec, cfg: GeneratorConfig,
                       key: tuple[int, int, int]) -> tuple[ObjectSpec, ...]:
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
                           index: int = 0, config: GeneratorConfig | None = None,
                           kin: PandaKinematics | None = None) -> Demonstration:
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


def _perform(spec: TaskSpec, scenario: str, scene: Scene, specs: Mapping[str, ObjectSpec], kin: PandaKinematics,
             cfg: GeneratorConfig, rng: np.random.Generator, seed: int, index: int, attempt: int) -> Demonstration:
    """Perform ``spec``'s script in ``scene`` and record it: the motion, the joint path, the wrist wrench,
    the labels and the image, drawn from ``rng`` in that order."""
    t = _frame_times(cfg)
    n = t.size
    timeline = _timeline(spec, cfg, rng)
    q_home = np.clip(kin.q_nominal + rng.normal(0, 0.04, 7), kin.lower + 0.1, kin.upper - 0.1)
    perf = Performer(spec, specs, scene, kin, cfg, rng, home=kin.fk(q_home))
    starts = np.cumsum([0.0] + [d for _, d in timeline])
    bounds = np.searchsorted(t, starts[:-1], side="left").tolist() + [n]
    steps = [s for s, _ in timeline]
    pieces = [perf.piece(step, (t[bounds[i]:bounds[i + 1]] - starts[i]) / dur, steps[i + 1:])
              for i, (step, dur) in enumerate(timeline)]
    Q, dQ, X_fk = _joint_path(pieces, q_home, t, kin, cfg, rng)
    p_WE, rvec = poses_to_pos_rvec(X_fk)
    f_E, tau_E = _wrist_wrench(pieces, X_fk, p_WE, cfg, rng)
    states = np.empty((n, NUM_FEATURES))
    states[:, 0:7], states[:, 7:14] = Q, dQ
    states[:, 14:17], states[:, 17:20] = p_WE, rvec
    states[:, 20:23], states[:, 23:26] = f_E, tau_E
    labels, seg_meta = _labels(timeline, bounds, n, cfg, rng)

    image = depth = image_meta = None
    if cfg.render_image:  # the scene before the task, the arm at the first state (Drake's image)
        from tbbf_planner.data.depth_sensor import simulate_depth_sensor
        from tbbf_planner.data.render_drake import DEFAULT_RENDERER, render_with

        shot = render_with(cfg.renderer, scene, rng=rng, robot_q=Q[0])
        image, depth = shot.rgb, simulate_depth_sensor(shot.depth, rng)
        image_meta = {"image_renderer": cfg.renderer or DEFAULT_RENDERER}
        if shot.robot_mask is not None:
            image_meta["image_robot_q"] = [float(v) for v in Q[0]]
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
        **(image_meta or {}),
    }
    demo = Demonstration(states=states, t=t, labels=labels, image=image, scene=scene.to_dict(), meta=meta,
                         depth=depth)
    return demo.validate()


def _joint_path(pieces: Sequence[Piece], q_home: np.ndarray, t: np.ndarray, kin: PandaKinematics,
                cfg: GeneratorConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, dq, FK(q)) of the hand path with tremor: inverse kinematics warm-started frame to frame from
    ``q_home``; dq is the derivative of the spline through q plus encoder noise.

    Raises:
        GenerationError: IK fails along the path, or a joint would move faster than a person guides it.
    """
    n = t.size
    X = np.concatenate([p.X_WE for p in pieces])
    tremor_mask = np.concatenate([np.full(p.X_WE.shape[0], p.tremor) for p in pieces]).astype(float)
    tremor_mask = gaussian_filter1d(tremor_mask, 1.5)
    dp = smooth_noise(rng, n, 3, 1.2, cfg.tremor_pos_std) * tremor_mask[:, None]
    dr = smooth_noise(rng, n, 3, 1.2, cfg.tremor_rot_std) * tremor_mask[:, None]
    if any(p.rests is not None for p in pieces):  # a surface the tool rests on takes the vertical tremor
        rests = np.concatenate([np.zeros(p.X_WE.shape[0]) if p.rests is None else p.rests for p in pieces])
        dp[:, 2] *= 1.0 - rests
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
    dQ = CubicSpline(t, Q, axis=0)(t, 1) + rng.normal(0, cfg.dq_noise_std, Q.shape)
    return Q, dQ, X_fk


def _wrist_wrench(pieces: Sequence[Piece], X_fk: np.ndarray, p_WE: np.ndarray, cfg: GeneratorConfig,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(force, torque) (n, 3) each on the hand at the TCP, in the TCP frame E: the payload's weight and
    inertia and the contact force, plus a slow random-walk drift and sensor noise."""
    n = X_fk.shape[0]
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
    return f_E, tau_E


def _labels(timeline: Sequence[tuple[Step, float]], bounds: Sequence[int], n: int, cfg: GeneratorConfig,
            rng: np.random.Generator) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Per-frame therblig labels (n,) and the segments' metadata: consecutive equal therbligs merged, the
    boundaries jittered like an annotator's."""
    seg_th, seg_obj, seg_b = [], [], [0]
    for i, (step, _) in enumerate(timeline):
        if seg_th and seg_th[-1] == step.therblig:
            seg_b[-1] = bounds[i + 1]
            continue
        seg_th.append(step.therblig)
        seg_obj.append(step.obj)
        seg_b.append(bounds[i + 1])
    jb = _jitter_labels(np.array(seg_b), n, cfg, rng)
    labels = np.empty(n, dtype=np.int64)
    seg_meta = []
    for th, obj, a, b in zip(seg_th, seg_obj, jb[:-1], jb[1:]):
        labels[a:b] = int(th)
        seg_meta.append({"therblig": th.code, "start": int(a), "stop": int(b), "object": obj})
    return labels, seg_meta


# ----------------------------------------------------------------------------- datasets
def _worker(args: tuple[str, str, int, int, str, GeneratorConfig, bool]) -> tuple[str, str]:
    """Generate one dataset file (kept when it exists and ``overwrite`` is False): (path, "made" or "kept")."""
    task, scenario, seed, index, out_dir, cfg, overwrite = args
    path = Path(out_dir) / f"{task}_{scenario}_s{seed}_{index:03d}.npz"
    if path.exists() and not overwrite:
        return str(path), "kept"
    demo = generate_demonstration(task, scenario, seed, index=index, config=cfg, kin=_kin_cached())
    demo.save(path, overwrite=True)
    return str(path), "made"


_KIN: PandaKinematics | None = None


def _kin_cached() -> PandaKinematics:
    """The process's kinematics model, built on first use (one per worker process)."""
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
