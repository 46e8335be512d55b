"""Demonstrations: the 26 state features, the on-disk format, loading, saving and validation.

A :class:`Demonstration` is one recording of a task: ``states`` ``(n, 26)`` sampled at times ``t``
``(n,)`` s (10 Hz for the generated ones), optional per-frame therblig ``labels`` ``(n,)``, the camera
``image`` of the scene taken before the task, and the ``scene`` (objects, table, camera and hand-eye
calibration) it was recorded in.

The 26 features, in order (:data:`STATE_FEATURES`):

=========  =====================  ==========================================================
columns    name                   meaning
=========  =====================  ==========================================================
0-6        ``q_1..q_7``           joint positions, rad
7-13       ``dq_1..dq_7``         joint velocities, rad/s
14-16      ``p_WE_x..z``          TCP position in the world (= robot base) frame, m
17-19      ``rvec_WE_x..z``       TCP orientation in W as a rotation vector, rad; unwrapped in
                                  time so that it is continuous (its norm may exceed pi)
20-22      ``force_E_x..z``       wrist force on the hand, in the TCP frame E, N
23-25      ``torque_E_x..z``      wrist torque on the hand about the TCP origin, in E, N·m
=========  =====================  ==========================================================

The wrench is the one a wrist force-torque sensor between flange and gripper reports after its
readings are referred to the TCP: the weight of a held payload, contact forces during Use, sensor
noise and slow drift. Force comes before torque, matching the ``[v; w]`` row order of the TCP
Jacobian in :mod:`tbbf_planner.robot`.

On disk a demonstration is a ``.npz`` archive (``numpy.savez_compressed``, no pickles) with keys
``states``, ``t``, optionally ``labels`` (int8), ``image`` (uint8 H×W×3), ``scene_json``,
``meta_json`` (task, seed, scenario, the object each segment acts on, ...), ``feature_names`` and
optionally ``depth_mm`` (uint16 H×W, the RGB-D camera's depth in mm, 0 = no reading);
``format_version`` is 1. Users' own recordings load from CSV with named columns
(:meth:`Demonstration.from_csv`).

Checks. :meth:`Demonstration.validate` (numpy only) checks the arrays and their physical sense: joint
positions within the Panda's limits (:class:`tbbf_planner.robot.PandaLimits`) plus
:data:`Q_TOLERANCE`, joint speeds within :data:`DQ_FACTOR` times the datasheet's, the wrist wrench within
:data:`FORCE_MAX` / :data:`TORQUE_MAX`, and time strictly increasing and uniformly sampled
(:data:`TIME_JITTER`) at a rate in :data:`RATE_RANGE_HZ` for at most :data:`MAX_DURATION_S`.
:meth:`Demonstration.check_consistency` (imports pinocchio and scipy) checks the states against each
other: the stored TCP pose against the forward kinematics of ``q``, and the joint speeds against the
joint positions. The loaders run both, then bring a recording made at another uniform rate to
:data:`RATE_HZ` (:meth:`Demonstration.resampled`, with a warning); the file itself is never changed.
Every error is a :class:`ValidationError` naming the file, the field (``states[q_3]``, ``t``), the frame
and what was expected.
"""

from __future__ import annotations

import csv
import json
import logging
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.therbligs import NUM_THERBLIGS, Segment, Therblig, labels_to_segments

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics, PandaLimits

__all__ = [
    "STATE_FEATURES",
    "NUM_FEATURES",
    "Q",
    "DQ",
    "P_WE",
    "RVEC_WE",
    "FORCE_E",
    "TORQUE_E",
    "WRENCH_E",
    "RATE_HZ",
    "Demonstration",
]

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1

#: The 26 state features, in order. The one place that names them.
STATE_FEATURES: tuple[str, ...] = (
    *(f"q_{i}" for i in range(1, 8)),
    *(f"dq_{i}" for i in range(1, 8)),
    "p_WE_x", "p_WE_y", "p_WE_z",
    "rvec_WE_x", "rvec_WE_y", "rvec_WE_z",
    "force_E_x", "force_E_y", "force_E_z",
    "torque_E_x", "torque_E_y", "torque_E_z",
)
NUM_FEATURES = len(STATE_FEATURES)

Q = slice(0, 7)
DQ = slice(7, 14)
P_WE = slice(14, 17)
RVEC_WE = slice(17, 20)
FORCE_E = slice(20, 23)
TORQUE_E = slice(23, 26)
WRENCH_E = slice(20, 26)

#: The sample rate every later stage works at (the segmentation networks were trained at it), Hz.
RATE_HZ = 10.0
#: rad: how far a joint position may lie outside the Panda's position limits (encoder and calibration).
Q_TOLERANCE = 0.02
#: A joint speed may reach this multiple of the datasheet's joint speed limit (measurement noise).
DQ_FACTOR = 1.5
#: N and N·m: bound on each wrist force and torque component, well beyond what the arm can exert (a
#: value above it is in other units or not a wrench).
FORCE_MAX = 500.0
TORQUE_MAX = 100.0
#: Hz: the sample rates a recording may have (time in seconds).
RATE_RANGE_HZ = (1.0, 10_000.0)
#: s: the longest demonstration.
MAX_DURATION_S = 3600.0
#: Each time step may differ from the recording's median step by this fraction of it.
TIME_JITTER = 0.1
#: m and rad: stored TCP pose vs the forward kinematics of q.
FK_POSITION_TOL = 0.005
FK_ROTATION_TOL = 0.02
#: Joint speeds vs positions: ``|(q[i+1] - q[i-1]) / (t[i+1] - t[i-1]) - (dq[i-1] + 4 dq[i] + dq[i+1]) / 6|``
#: (Simpson's rule: both sides are the mean speed over the two steps, exact to O(dt^4) for a smooth
#: motion, so 10-Hz sampling leaves only the speed's noise) may be at most
#: ``DQ_ABS_TOL + DQ_REL_TOL * speed`` rad/s.
DQ_ABS_TOL = 0.05
DQ_REL_TOL = 0.1
#: Relative difference of a recording's rate from :data:`RATE_HZ` below which it is not resampled.
_RATE_EQUAL = 1e-3

_KIN = threading.local()


def _kinematics() -> PandaKinematics:
    """A Panda model per thread (Pinocchio's data is not thread-safe), built on first use."""
    kin = getattr(_KIN, "kin", None)
    if kin is None:
        from tbbf_planner.robot import PandaKinematics

        kin = _KIN.kin = PandaKinematics()
    return kin


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration of a task.

    Attributes:
        states: ``(n, 26)`` float64, the features of :data:`STATE_FEATURES`.
        t: ``(n,)`` float64 s, strictly increasing.
        labels: ``(n,)`` int, therblig codes per frame (:class:`~tbbf_planner.therbligs.Therblig`), or None.
        image: ``(H, W, 3)`` uint8 RGB camera image of the scene before the task, or None.
        scene: the scene (:class:`tbbf_planner.scene.Scene`) as a JSON-able dict, or None.
        meta: free JSON-able metadata (task, seed, scenario, segment-object bindings, ...).
        source: the file it was loaded from, for error messages.
        depth: ``(H, W)`` float32 depth image (z in the camera frame, m, whole millimetres; NaN = no reading)
            taken with ``image``, or None.
    """

    states: np.ndarray
    t: np.ndarray
    labels: np.ndarray | None = None
    image: np.ndarray | None = None
    scene: dict[str, Any] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    source: str | None = None
    depth: np.ndarray | None = None

    # ------------------------------------------------------------------ views
    @property
    def n_frames(self) -> int:
        return int(self.states.shape[0])

    @property
    def dt(self) -> float:
        """Median sample period, s."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def q(self) -> np.ndarray:
        return self.states[:, Q]

    @property
    def dq(self) -> np.ndarray:
        return self.states[:, DQ]

    @property
    def p_WE(self) -> np.ndarray:
        return self.states[:, P_WE]

    @property
    def rvec_WE(self) -> np.ndarray:
        return self.states[:, RVEC_WE]

    @property
    def wrench_E(self) -> np.ndarray:
        return self.states[:, WRENCH_E]

    @property
    def task(self) -> str | None:
        return self.meta.get("task")

    @property
    def segments(self) -> list[Segment]:
        """Segments from the labels, with the object each acts on when the metadata knows it."""
        if self.labels is None:
            return []
        segs = labels_to_segments(self.labels)
        bound = self.meta.get("segments")
        if bound and len(bound) == len(segs):
            segs = [replace(s, obj=b.get("object")) if b.get("therblig") == s.therblig.code else s
                    for s, b in zip(segs, bound)]
        return segs

    def scene_obj(self):
        """The scene as a :class:`tbbf_planner.scene.Scene` (imported lazily)."""
        if self.scene is None:
            return None
        from tbbf_planner.scene import Scene

        return Scene.from_dict(self.scene)

    # ------------------------------------------------------------- validation
    @property
    def rate_hz(self) -> float:
        """Mean sample rate, Hz (of a validated, uniformly sampled demonstration)."""
        return (self.n_frames - 1) / self.duration

    def validate(self, limits: PandaLimits | None = None) -> Demonstration:
        """Check shapes, finiteness, the states' physical range, time and labels (module docstring).

        Args:
            limits: the robot's limits (default :meth:`tbbf_planner.robot.PandaLimits.load`).

        Raises:
            ValidationError: naming the file, the field (``states[q_3]``, ``t``, ...), the frame and what
                was expected.
        """
        self._check_states()
        self._check_time()
        self._check_range(limits)
        src, n = self.source, self.n_frames
        if self.labels is not None:
            lab = self.labels
            if not isinstance(lab, np.ndarray) or lab.shape != (n,):
                raise ValidationError(f"labels has shape {getattr(lab, 'shape', None)}", file=src,
                                      field="labels", expected=f"({n},)")
            if not np.issubdtype(lab.dtype, np.integer):
                raise ValidationError(f"labels has dtype {lab.dtype}", file=src, field="labels",
                                      expected="integers")
            out = (lab < 0) | (lab >= NUM_THERBLIGS)
            if out.any():
                frame = int(np.flatnonzero(out)[0])
                raise ValidationError(f"label {int(lab[frame])} out of range", file=src, field="labels",
                                      frame=frame, expected=f"a therblig code 0..{NUM_THERBLIGS - 1}")
        if self.image is not None:
            im = self.image
            if not isinstance(im, np.ndarray) or im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
                raise ValidationError(f"image has shape {getattr(im, 'shape', None)} dtype {getattr(im, 'dtype', None)}",
                                      file=src, field="image", expected="(H, W, 3) uint8 RGB")
        self._check_depth()
        if self.scene is not None and not isinstance(self.scene, dict):
            raise ValidationError("scene is not a mapping", file=src, field="scene", expected="a scene dict")
        return self

    def _check_depth(self) -> None:
        """``depth``: (H, W) floating point, the image's size, > 0 m or NaN."""
        d = self.depth
        if d is None:
            return
        hw = None if self.image is None else self.image.shape[:2]
        ok = isinstance(d, np.ndarray) and d.ndim == 2 and np.issubdtype(d.dtype, np.floating) \
            and (hw is None or d.shape == hw)
        if not ok or np.isinf(d).any() or bool(((d[np.isfinite(d)] <= 0) | (d[np.isfinite(d)] > 65.5)).any()):
            raise ValidationError(f"depth has shape {getattr(d, 'shape', None)} dtype {getattr(d, 'dtype', None)}",
                                  file=self.source, field="depth",
                                  expected=f"a float (H, W){'' if hw is None else f' = {hw}'} depth image, 0..65.5 m or NaN")

    def _check_states(self) -> None:
        src = self.source
        s = self.states
        if not isinstance(s, np.ndarray) or s.ndim != 2 or s.shape[1] != NUM_FEATURES:
            shape = getattr(s, "shape", None)
            raise ValidationError(f"states has shape {shape}", file=src, field="states",
                                  expected=f"(n, {NUM_FEATURES}) with columns {STATE_FEATURES[0]}..{STATE_FEATURES[-1]}")
        n = s.shape[0]
        if n < 2:
            raise ValidationError(f"states has {n} frame(s)", file=src, field="states", expected="at least 2 frames")
        if not np.issubdtype(s.dtype, np.floating):
            raise ValidationError(f"states has dtype {s.dtype}", file=src, field="states", expected="floating point")
        bad = ~np.isfinite(s)
        if bad.any():
            frame, col = (int(v) for v in np.argwhere(bad)[0])
            raise ValidationError(f"non-finite value {float(s[frame, col])!r}", file=src,
                                  field=f"states[{STATE_FEATURES[col]}]", frame=frame, expected="a finite number")

    def _check_time(self) -> None:
        """``t``: finite, strictly increasing, uniformly sampled at a rate in :data:`RATE_RANGE_HZ`, at most
        :data:`MAX_DURATION_S` long."""
        src, t, n = self.source, self.t, self.n_frames
        if not isinstance(t, np.ndarray) or t.shape != (n,):
            raise ValidationError(f"t has shape {getattr(t, 'shape', None)}", file=src, field="t", expected=f"({n},)")
        if not np.isfinite(t).all():
            frame = int(np.flatnonzero(~np.isfinite(t))[0])
            raise ValidationError("non-finite time", file=src, field="t", frame=frame, expected="a finite number")
        dt = np.diff(t)
        if (dt <= 0).any():
            frame = int(np.flatnonzero(dt <= 0)[0]) + 1
            raise ValidationError(f"time {float(t[frame])!r} s does not increase (previous {float(t[frame - 1])!r} s)",
                                  file=src, field="t", frame=frame, expected="strictly increasing time")
        step = float(np.median(dt))
        lo_hz, hi_hz = RATE_RANGE_HZ
        if not 1.0 / hi_hz <= step <= 1.0 / lo_hz:
            raise ValidationError(f"the median time step is {step:.6g} s ({1.0 / step:.6g} Hz)", file=src, field="t",
                                  frame=1, expected=f"a sample rate of {lo_hz:g}..{hi_hz:g} Hz (time in seconds)")
        off = np.abs(dt - step) > TIME_JITTER * step
        if off.any():
            i = int(np.flatnonzero(off)[0])
            what = "time jumps" if dt[i] > step else "the time step shrinks"
            raise ValidationError(f"{what}: t = {float(t[i + 1])!r} s comes {dt[i]:.6g} s after frame {i}, "
                                  f"whose t = {float(t[i])!r} s", file=src, field="t", frame=i + 1,
                                  expected=f"uniform sampling: t = {t[i] + step:.6g} s (steps of {step:.6g} s "
                                           f"± {TIME_JITTER:.0%}; resample a recording with gaps or rate changes)")
        if t[-1] - t[0] > MAX_DURATION_S:
            raise ValidationError(f"the recording lasts {t[-1] - t[0]:.6g} s", file=src, field="t", frame=n - 1,
                                  expected=f"a demonstration of at most {MAX_DURATION_S:g} s")

    def _check_range(self, limits: PandaLimits | None) -> None:
        """Joint positions and speeds within the robot's range, the wrench within sane bounds."""
        if limits is None:
            from tbbf_planner.robot.limits import PandaLimits

            limits = PandaLimits.load()
        s = self.states
        q_lo, q_hi = limits.q_min - Q_TOLERANCE, limits.q_max + Q_TOLERANCE
        dq_hi = DQ_FACTOR * limits.dq_max
        checks = (
            (Q, q_lo, q_hi, "rad", f"the Panda's position limits ± {Q_TOLERANCE} rad"),
            (DQ, -dq_hi, dq_hi, "rad/s", f"{DQ_FACTOR} × the Panda's joint speed limits"),
            (FORCE_E, np.full(3, -FORCE_MAX), np.full(3, FORCE_MAX), "N", "a wrist force in N"),
            (TORQUE_E, np.full(3, -TORQUE_MAX), np.full(3, TORQUE_MAX), "N·m", "a wrist torque in N·m"),
        )
        for cols, lo, hi, unit, why in checks:
            x = s[:, cols]
            bad = (x < lo) | (x > hi)
            if bad.any():
                frame, j = (int(v) for v in np.argwhere(bad)[0])
                name = STATE_FEATURES[cols.start + j]
                raise ValidationError(f"{name} = {x[frame, j]:.6g} {unit} is out of range", file=self.source,
                                      field=f"states[{name}]", frame=frame,
                                      expected=f"{name} within [{lo[j]:.4f}, {hi[j]:.4f}] {unit} ({why})")

    def check_consistency(self, kin: PandaKinematics | None = None) -> Demonstration:
        """Check the states against each other: the stored TCP pose against the forward kinematics of ``q``
        (in W, through the scene's ``X_WB``) within :data:`FK_POSITION_TOL` / :data:`FK_ROTATION_TOL`, and
        the joint speeds against the joint positions (:data:`DQ_ABS_TOL`). Imports pinocchio and scipy.

        Args:
            kin: the robot model (default: the Panda of ``models/panda``, one per thread).

        Raises:
            ValidationError: naming the file, the field, the frame and what was expected.
        """
        from scipy.spatial.transform import Rotation

        kin = _kinematics() if kin is None else kin
        try:
            X_WB = np.asarray((self.scene or {}).get("X_WB", np.eye(4)), dtype=np.float64)
        except (TypeError, ValueError):
            X_WB = np.zeros(0)
        if X_WB.shape != (4, 4) or not np.isfinite(X_WB).all():
            raise ValidationError(f"X_WB has shape {X_WB.shape}", file=self.source, field="scene.X_WB",
                                  expected="a finite 4x4 pose of the robot base in W")
        X_WE = X_WB @ kin.fk_batch(self.q)
        err = X_WE[:, :3, 3] - self.p_WE
        dp = np.linalg.norm(err, axis=1)
        if (dp > FK_POSITION_TOL).any():
            frame = int(np.flatnonzero(dp > FK_POSITION_TOL)[0])
            name = STATE_FEATURES[P_WE.start + int(np.argmax(np.abs(err[frame])))]
            raise ValidationError(f"the stored TCP position is {dp[frame]:.4g} m from the forward kinematics of q",
                                  file=self.source, field=f"states[{name}]", frame=frame,
                                  expected=f"p_WE within {FK_POSITION_TOL} m of FK(q) (m, in W, the Panda's TCP)")
        R_stored = Rotation.from_rotvec(self.rvec_WE).as_matrix()
        ang = Rotation.from_matrix(np.einsum("nji,njk->nik", R_stored, X_WE[:, :3, :3])).magnitude()
        if (ang > FK_ROTATION_TOL).any():
            frame = int(np.flatnonzero(ang > FK_ROTATION_TOL)[0])
            raise ValidationError(f"the stored TCP orientation is {ang[frame]:.4g} rad from the forward kinematics "
                                  "of q", file=self.source, field="states[rvec_WE_x]", frame=frame,
                                  expected=f"rvec_WE within {FK_ROTATION_TOL} rad of FK(q) (a rotation vector in rad)")
        if self.n_frames >= 3:
            t, q, dq = self.t, self.q, self.dq
            moved = (q[2:] - q[:-2]) / (t[2:] - t[:-2])[:, None]
            mean_dq = (dq[:-2] + 4.0 * dq[1:-1] + dq[2:]) / 6.0
            tol = DQ_ABS_TOL + DQ_REL_TOL * np.maximum(np.abs(moved), np.abs(mean_dq))
            bad = np.abs(moved - mean_dq) > tol
            if bad.any():
                i, j = (int(v) for v in np.argwhere(bad)[0])
                name = STATE_FEATURES[DQ.start + j]
                raise ValidationError(f"{name} = {dq[i + 1, j]:.4g} rad/s, but the joint positions move at "
                                      f"{moved[i, j]:.4g} rad/s here", file=self.source, field=f"states[{name}]",
                                      frame=i + 1, expected=f"joint speeds within {tol[i, j]:.3g} rad/s of the "
                                      f"differences of q_{j + 1} over time (rad/s)")
        return self

    def resampled(self, rate_hz: float = RATE_HZ) -> Demonstration:
        """This demonstration at ``rate_hz`` over the same time span (starting at ``t[0]``).

        Joint positions are interpolated by cubic Hermite interpolation with their speeds and the speeds are
        its derivative (they keep their values at the recorded frames), every other state is interpolated
        linearly (the rotation vector is continuous in time), labels come from the nearest frame, and the
        segment bounds in ``meta["segments"]`` follow the labels; ``meta["resampled_from"]`` records the
        original rate and frame count. Image, scene and source are kept.
        """
        lo_hz, hi_hz = RATE_RANGE_HZ
        if not lo_hz <= rate_hz <= hi_hz:
            raise ValidationError(f"rate {rate_hz!r} Hz", field="rate_hz", expected=f"{lo_hz:g}..{hi_hz:g} Hz")
        t, s = self.t, self.states
        n_new = int(np.floor((t[-1] - t[0]) * rate_hz + 1e-6)) + 1
        t_new = t[0] + np.arange(n_new) / rate_hz
        k = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, self.n_frames - 2)
        h = (t[k + 1] - t[k])[:, None]
        u = np.clip((t_new[:, None] - t[k][:, None]) / h, 0.0, 1.0)
        states = s[k] + u * (s[k + 1] - s[k])
        q0, q1, v0, v1 = s[k, Q], s[k + 1, Q], s[k, DQ] * h, s[k + 1, DQ] * h
        states[:, Q] = ((2 * u ** 3 - 3 * u ** 2 + 1) * q0 + (u ** 3 - 2 * u ** 2 + u) * v0
                        + (3 * u ** 2 - 2 * u ** 3) * q1 + (u ** 3 - u ** 2) * v1)
        states[:, DQ] = ((6 * u ** 2 - 6 * u) * (q0 - q1) + (3 * u ** 2 - 4 * u + 1) * v0
                         + (3 * u ** 2 - 2 * u) * v1) / h
        nearest = np.where(u[:, 0] < 0.5, k, k + 1)
        meta = dict(self.meta)
        meta["resampled_from"] = {"rate_hz": self.rate_hz, "n_frames": self.n_frames}
        if isinstance(meta.get("segments"), list):
            segs = []
            for seg in meta["segments"]:
                a, b = (int(np.searchsorted(nearest, seg[key])) if isinstance(seg, dict) and key in seg else None
                        for key in ("start", "stop"))
                if a is None or b is None or b > a:
                    segs.append(seg if a is None or b is None else {**seg, "start": a, "stop": b})
            meta["segments"] = segs
        return replace(self, states=states, t=t_new, meta=meta,
                       labels=None if self.labels is None else self.labels[nearest])

    def _loaded(self) -> Demonstration:
        """What the loaders return: validated, checked for consistency, at :data:`RATE_HZ`."""
        self.validate()
        self.check_consistency()
        if abs(self.rate_hz / RATE_HZ - 1.0) <= _RATE_EQUAL:
            return self
        out = self.resampled(RATE_HZ)
        logger.warning("%s: recorded at %.6g Hz (%d frames); resampled to %g Hz (%d frames) for the segmenter "
                       "(the file is unchanged)", self.source, self.rate_hz, self.n_frames, RATE_HZ, out.n_frames)
        return out.validate()

    # ---------------------------------------------------------------- npz I/O
    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Validate and write the ``.npz`` file atomically; refuses to overwrite unless ``overwrite``."""
        self.validate()
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(FORMAT_VERSION),
            "states": np.asarray(self.states, dtype=np.float64),
            "t": np.asarray(self.t, dtype=np.float64),
            "feature_names": np.array(STATE_FEATURES),
            "meta_json": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        if self.labels is not None:
            arrays["labels"] = self.labels.astype(np.int8)
        if self.image is not None:
            arrays["image"] = self.image
        if self.depth is not None:
            ok = np.isfinite(self.depth)
            arrays["depth_mm"] = np.where(ok, np.round(np.where(ok, self.depth, 0.0) * 1000.0), 0).astype(np.uint16)
        if self.scene is not None:
            arrays["scene_json"] = np.array(json.dumps(self.scene, sort_keys=True))
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path) -> Demonstration:
        """Load a ``.npz`` demonstration (or a ``.csv`` via :meth:`from_csv`): validated, checked for
        consistency (:meth:`check_consistency`) and, when recorded at another uniform rate, resampled to
        :data:`RATE_HZ` (the file is not changed)."""
        from tbbf_planner._validate import check_type

        path = Path(check_type(path, (str, Path), "path", "a file path (str or Path)"))
        if not path.exists():
            raise ValidationError("no such file", file=path, expected="an existing .npz or .csv demonstration")
        if path.suffix.lower() == ".csv":
            return cls.from_csv(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is one user error
            raise ValidationError(f"cannot read as .npz ({exc})", file=path, expected="a demonstration .npz") from None
        for key in ("states", "t"):
            if key not in data:
                raise ValidationError(f"missing array '{key}'", file=path, field=key,
                                      expected="keys states, t (labels, image, scene_json, meta_json optional)")
        if "feature_names" in data and tuple(str(x) for x in data["feature_names"]) != STATE_FEATURES:
            raise ValidationError("feature_names differ from the 26 state features", file=path,
                                  field="feature_names", expected=", ".join(STATE_FEATURES))
        version = int(data.get("format_version", np.array(FORMAT_VERSION)))
        if version > FORMAT_VERSION:
            raise ValidationError(f"format_version {version} is newer than this library", file=path,
                                  field="format_version", expected=f"<= {FORMAT_VERSION}")
        labels = data.get("labels")
        if labels is not None and not (labels.dtype.kind in "iu" or (labels.dtype.kind == "f" and labels.size
                                                                      and np.all(labels == np.round(labels)))):
            raise ValidationError(f"labels of dtype {labels.dtype}" + (" with fractions" if labels.dtype.kind == "f" else ""),
                                  file=path, field="labels", expected="integer therblig indices 0..6")

        def from_json(key: str, default):
            try:
                return json.loads(str(data[key])) if key in data else default
            except ValueError as exc:
                raise ValidationError(f"not valid JSON ({exc})", file=path, field=key, expected="a JSON text") from None

        demo = cls(
            states=np.asarray(data["states"]),
            t=np.asarray(data["t"]),
            labels=None if labels is None else labels.astype(np.int64),
            image=data.get("image"),
            scene=from_json("scene_json", None),
            meta=from_json("meta_json", {}),
            source=str(path),
            depth=(np.where(data["depth_mm"] > 0, data["depth_mm"] / 1000.0, np.nan).astype(np.float32)
                   if "depth_mm" in data else None),
        )
        return demo._loaded()

    # ---------------------------------------------------------------- CSV I/O
    @classmethod
    def from_csv(cls, path: str | Path, *, image: np.ndarray | None = None,
                 scene: dict[str, Any] | None = None, rate_hz: float = 10.0) -> Demonstration:
        """Load a recording from CSV with a header naming the 26 :data:`STATE_FEATURES` columns.

        Optional columns: ``t`` (s; otherwise frames are spaced at ``rate_hz``) and ``label`` (a therblig
        short code such as ``TE`` or an integer). Extra columns are ignored (and logged). Checked and
        resampled as :meth:`load` does.
        """
        path = Path(path)
        try:
            with open(path, newline="") as fh:
                reader = csv.DictReader(fh)
                header = reader.fieldnames or []
                missing = [c for c in STATE_FEATURES if c not in header]
                if missing:
                    raise ValidationError(f"missing column(s) {', '.join(missing)}", file=path, field="header",
                                          expected="the 26 columns " + ", ".join(STATE_FEATURES))
                extra = [c for c in header if c not in STATE_FEATURES and c not in ("t", "label")]
                if extra:
                    logger.info("%s: ignoring extra columns %s", path, extra)
                rows = list(reader)
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ValidationError(f"cannot read as CSV ({exc})", file=path,
                                  expected="a UTF-8 CSV text with a header row") from None
        n = len(rows)
        states = np.empty((n, NUM_FEATURES))
        t = np.arange(n) / rate_hz
        labels = np.empty(n, dtype=np.int64) if "label" in header else None
        for i, row in enumerate(rows):
            for j, name in enumerate(STATE_FEATURES):
                try:
                    states[i, j] = float(row[name])
                except (TypeError, ValueError):
                    raise ValidationError(f"value {row[name]!r} is not a number", file=path, field=name,
                                          frame=i, expected="a float") from None
            if "t" in header:
                try:
                    t[i] = float(row["t"])
                except (TypeError, ValueError):
                    raise ValidationError(f"value {row['t']!r} is not a number", file=path, field="t",
                                          frame=i, expected="time in s") from None
            if labels is not None:
                try:
                    labels[i] = int(Therblig.from_code(row["label"]))
                except ValidationError:
                    raise ValidationError(f"unknown therblig {row['label']!r}", file=path, field="label",
                                          frame=i, expected="R, TE, D, G, U, TL, RL or 0..6") from None
        return cls(states=states, t=t, labels=labels, image=image, scene=scene,
                   meta={"source_format": "csv"}, source=str(path))._loaded()

    def to_csv(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write the states (with ``t`` and, when present, ``label`` codes) as CSV, atomically."""
        import io

        self.validate()
        buf = io.StringIO()
        w = csv.writer(buf)
        header = ["t", *STATE_FEATURES] + (["label"] if self.labels is not None else [])
        w.writerow(header)
        for i in range(self.n_frames):
            row = [repr(float(self.t[i]))] + [repr(float(v)) for v in self.states[i]]
            if self.labels is not None:
                row.append(Therblig(int(self.labels[i])).code)
            w.writerow(row)
        return atomic_write_bytes(path, buf.getvalue().encode(), overwrite=overwrite)
