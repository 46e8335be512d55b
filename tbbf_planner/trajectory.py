"""Trajectory artefacts shared by the transfer, timing and simulation stages.

* :class:`JointPath` — what the transfer optimisation produces: joint knots along the retargeted path,
  each tagged with the demonstration time it came from and the therblig segment it belongs to, the
  contact wrench the task expects there, and the gripper events (close at the end of a Grasp, open at
  the end of a Release).
* :class:`TimedTrajectory` — what time-parameterisation produces: ``q(t), dq(t), ddq(t)`` sampled
  densely, with the same segment tags and gripper events in time, evaluable at any ``t``.

Both save to and load from ``.npz`` (atomic, no pickles) so a user can keep and inspect them.
"""

from __future__ import annotations

import io
import json
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Segment

__all__ = ["GripperEvent", "JointPath", "TimedTrajectory"]


@dataclass(frozen=True)
class GripperEvent:
    """The gripper closes on (``action="close"``) or opens from (``"open"``) ``obj`` at knot/time ``at``.

    ``at`` is a knot index in a :class:`JointPath` and a time in s in a :class:`TimedTrajectory`.
    """

    at: float
    action: str
    obj: str

    def __post_init__(self) -> None:
        if self.action not in ("close", "open"):
            raise ValidationError(f"gripper action {self.action!r}", field="action", expected="'close' or 'open'")

    def to_dict(self) -> dict:
        return {"at": float(self.at), "action": self.action, "object": self.obj}

    @classmethod
    def from_dict(cls, d: dict) -> GripperEvent:
        return cls(float(d["at"]), str(d["action"]), str(d["object"]))


def _save_npz(path: str | Path, arrays: dict[str, np.ndarray], meta: dict, overwrite: bool) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, meta_json=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)


def _load_npz(path: str | Path, kind: str) -> tuple[dict[str, np.ndarray], dict]:
    path = Path(path)
    if not path.exists():
        raise ValidationError("no such file", file=path, expected=f"a {kind} .npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001
        raise ValidationError(f"cannot read as .npz ({exc})", file=path, expected=f"a {kind} .npz") from None
    meta = json.loads(str(data.pop("meta_json"))) if "meta_json" in data else {}
    if meta.get("kind") != kind:
        raise ValidationError(f"this is a {meta.get('kind', 'unknown')!r} file", file=path, field="kind",
                              expected=kind)
    return data, meta


@contextmanager
def _in_file(path: str | Path):
    """A :class:`ValidationError` raised inside names ``path`` when it names no file itself; a missing
    array is one too."""
    try:
        yield
    except ValidationError as e:
        if e.file is not None:
            raise
        raise ValidationError(e.message, file=path, field=e.field, frame=e.frame, therblig=e.therblig,
                              expected=e.expected) from None
    except KeyError as e:
        raise ValidationError(f"missing entry {e}", file=path, expected="a file written by tbbf_planner") from None


def npz_kind(path: str | Path) -> str | None:
    """The ``kind`` an artefact .npz declares in its metadata (``"joint_path"``, ``"timed_trajectory"``;
    None for demonstrations, unreadable and other files)."""
    path = Path(path)
    if path.suffix.lower() != ".npz" or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if "meta_json" not in z.files:
                return None
            return json.loads(str(z["meta_json"])).get("kind")
    except Exception:  # noqa: BLE001 - unreadable files are reported by the loader
        return None


def _check_q(q: np.ndarray, name: str, n: int | None = None) -> None:
    if not isinstance(q, np.ndarray) or q.ndim != 2 or q.shape[1] != 7 or (n is not None and q.shape[0] != n):
        raise ValidationError(f"shape {getattr(q, 'shape', None)}", field=name,
                              expected=f"({n if n is not None else 'N'}, 7) rad")
    if not np.isfinite(q).all():
        i = int(np.argwhere(~np.isfinite(q))[0, 0])
        raise ValidationError("non-finite value", field=name, frame=i, expected="finite joint values")


@dataclass(frozen=True, eq=False)
class JointPath:
    """Joint knots of a transferred task.

    Attributes:
        q: ``(N, 7)`` rad, joint positions at the knots.
        t_demo: ``(N,)`` s, the demonstration time each knot retargets (non-decreasing); timing keeps
            the demonstration's pace where a therblig asks for it (Use, Rest, Delay).
        segment: ``(N,)`` int, index into ``segments`` of the segment each knot belongs to.
        segments: the therblig segments, with the object each acts on; ``start/stop`` are knot indices.
        wrench_W: ``(N, 6)`` expected contact wrench on the hand at the TCP in W, ``[f (N); tau (N·m)]``
            (zeros where there is no contact), for torque limits during retiming.
        events: gripper events with ``at`` a knot index.
        meta: free JSON-able metadata (problem, back-end, ...).
    """

    q: np.ndarray
    t_demo: np.ndarray
    segment: np.ndarray
    segments: tuple[Segment, ...]
    wrench_W: np.ndarray | None = None
    events: tuple[GripperEvent, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> JointPath:
        _check_q(self.q, "q")
        n = self.q.shape[0]
        if self.t_demo.shape != (n,) or (np.diff(self.t_demo) < 0).any():
            raise ValidationError("t_demo must be (N,) and non-decreasing", field="t_demo")
        if self.segment.shape != (n,) or self.segment.min(initial=0) < 0 or \
                self.segment.max(initial=0) >= max(len(self.segments), 1):
            raise ValidationError("segment indices out of range", field="segment",
                                  expected=f"(N,) ints in 0..{len(self.segments) - 1}")
        if self.wrench_W is not None and self.wrench_W.shape != (n, 6):
            raise ValidationError(f"shape {self.wrench_W.shape}", field="wrench_W", expected=f"({n}, 6)")
        return self

    @property
    def n_knots(self) -> int:
        return int(self.q.shape[0])

    @classmethod
    def from_demonstration(cls, demo, *, stride: int = 1) -> JointPath:
        """The demonstration's own joint path (every ``stride``-th frame, segment boundaries kept),
        with gripper events at the end of each Grasp (close) and Release (open) segment.

        This is the identity transfer (the objects did not move); useful as a reference and in tests.
        """
        from tbbf_planner.therbligs import Therblig

        segs = demo.segments
        if not segs:
            raise ValidationError("the demonstration has no labels to take segments from", file=demo.source,
                                  field="labels")
        keep = sorted(set(range(0, demo.n_frames, max(int(stride), 1))) | {s.start for s in segs} |
                      {demo.n_frames - 1})
        keep = np.array(keep)
        seg_of_frame = np.empty(demo.n_frames, dtype=np.int64)
        for i, s in enumerate(segs):
            seg_of_frame[s.start:s.stop] = i
        seg_idx = seg_of_frame[keep]
        new_segs, events = [], []
        held: str | None = None
        for i, s in enumerate(segs):
            idx = np.flatnonzero(seg_idx == i)
            new_segs.append(Segment(s.therblig, int(idx[0]), int(idx[-1]) + 1, s.obj))
            end = int(idx[-1]) + 1 if idx[-1] + 1 < keep.size else int(idx[-1])
            if s.therblig is Therblig.GRASP and s.obj:
                events.append(GripperEvent(end, "close", s.obj))
                held = s.obj
            elif s.therblig is Therblig.RELEASE and held is not None:
                events.append(GripperEvent(end, "open", held))  # opens on the held object, not the target
                held = None
        wrench = None
        try:
            from tbbf_planner.demo import WRENCH_E
            from scipy.spatial.transform import Rotation

            R = Rotation.from_rotvec(demo.rvec_WE[keep]).as_matrix()
            w = demo.states[keep][:, WRENCH_E]
            wrench = np.concatenate([np.einsum("nij,nj->ni", R, w[:, :3]), np.einsum("nij,nj->ni", R, w[:, 3:])], 1)
        except Exception:  # noqa: BLE001 - the wrench is optional
            wrench = None
        return cls(q=demo.q[keep].copy(), t_demo=demo.t[keep].copy(), segment=seg_idx, segments=tuple(new_segs),
                   wrench_W=wrench, events=tuple(events),
                   meta={"source": "demonstration", "task": demo.meta.get("task")}).validate()

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        self.validate()
        arrays = {"q": self.q, "t_demo": self.t_demo, "segment": self.segment.astype(np.int32)}
        if self.wrench_W is not None:
            arrays["wrench_W"] = self.wrench_W
        meta = {"kind": "joint_path", "segments": [s.to_dict() for s in self.segments],
                "events": [e.to_dict() for e in self.events], "meta": self.meta}
        return _save_npz(path, arrays, meta, overwrite)

    @classmethod
    def load(cls, path: str | Path) -> JointPath:
        data, meta = _load_npz(path, "joint_path")
        with _in_file(path):
            return cls(q=data["q"], t_demo=data["t_demo"], segment=data["segment"].astype(np.int64),
                       segments=tuple(Segment.from_dict(s) for s in meta["segments"]),
                       wrench_W=data.get("wrench_W"), events=tuple(GripperEvent.from_dict(e) for e in meta["events"]),
                       meta=meta.get("meta", {})).validate()


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """A time-parameterised joint trajectory, sampled densely and evaluable at any time.

    Attributes:
        t: ``(M,)`` s, strictly increasing, starting at 0.
        q, dq, ddq: ``(M, 7)`` rad, rad/s, rad/s² at the samples.
        segment: ``(M,)`` int, index into ``segments``.
        segments: therblig segments; ``start/stop`` are sample indices.
        events: gripper events with ``at`` in s.
        meta: free JSON-able metadata (timing method, limits used, verification results).
        wrench_W: ``(M, 6)`` or None, the contact wrench the environment is to exert on the hand at the
            TCP in W, ``[f (N); tau (N·m)]``, during Use (zeros elsewhere): the feed-forward of a
            force-controlled Use, so that a tool presses as the demonstration did.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    segment: np.ndarray
    segments: tuple[Segment, ...]
    events: tuple[GripperEvent, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    wrench_W: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def validate(self) -> TimedTrajectory:
        m = self.t.shape[0]
        if self.t.ndim != 1 or m < 2 or (np.diff(self.t) <= 0).any():
            raise ValidationError("t must be (M,) strictly increasing with M >= 2", field="t")
        for name in ("q", "dq", "ddq"):
            _check_q(getattr(self, name), name, m)
        if self.segment.shape != (m,):
            raise ValidationError(f"shape {self.segment.shape}", field="segment", expected=f"({m},)")
        if self.wrench_W is not None and (self.wrench_W.shape != (m, 6) or not np.isfinite(self.wrench_W).all()):
            raise ValidationError(f"shape {self.wrench_W.shape}", field="wrench_W", expected=f"finite ({m}, 6)")
        return self

    def at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q, dq, ddq`` at time(s) ``t`` (clamped to the trajectory), by cubic Hermite interpolation of
        ``q`` with ``dq`` (and linear interpolation of ``ddq``)."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t[0], self.t[-1])
        i = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, self.t.size - 2)
        h = self.t[i + 1] - self.t[i]
        s = ((tt - self.t[i]) / h)[:, None]
        q0, q1, v0, v1 = self.q[i], self.q[i + 1], self.dq[i] * h[:, None], self.dq[i + 1] * h[:, None]
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        q = h00 * q0 + h10 * v0 + h01 * q1 + h11 * v1
        dh00, dh10, dh01, dh11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        dq = (dh00 * q0 + dh10 * v0 + dh01 * q1 + dh11 * v1) / h[:, None]
        ddq = (1 - s) * self.ddq[i] + s * self.ddq[i + 1]
        if np.ndim(t) == 0:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        self.validate()
        arrays = {"t": self.t, "q": self.q, "dq": self.dq, "ddq": self.ddq, "segment": self.segment.astype(np.int32)}
        if self.wrench_W is not None:
            arrays["wrench_W"] = self.wrench_W
        meta = {"kind": "timed_trajectory", "segments": [s.to_dict() for s in self.segments],
                "events": [e.to_dict() for e in self.events], "meta": self.meta}
        return _save_npz(path, arrays, meta, overwrite)

    @classmethod
    def load(cls, path: str | Path) -> TimedTrajectory:
        data, meta = _load_npz(path, "timed_trajectory")
        with _in_file(path):
            return cls(t=data["t"], q=data["q"], dq=data["dq"], ddq=data["ddq"],
                       segment=data["segment"].astype(np.int64),
                       segments=tuple(Segment.from_dict(s) for s in meta["segments"]),
                       events=tuple(GripperEvent.from_dict(e) for e in meta["events"]), meta=meta.get("meta", {}),
                       wrench_W=data.get("wrench_W")).validate()
