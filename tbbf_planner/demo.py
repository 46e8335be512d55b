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
``meta_json`` (task, seed, scenario, the object each segment acts on, ...) and ``feature_names``;
``format_version`` is 1. Users' own recordings load from CSV with named columns
(:meth:`Demonstration.from_csv`).
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.therbligs import NUM_THERBLIGS, Segment, Therblig, labels_to_segments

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
    """

    states: np.ndarray
    t: np.ndarray
    labels: np.ndarray | None = None
    image: np.ndarray | None = None
    scene: dict[str, Any] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    source: str | None = None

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
    def validate(self) -> Demonstration:
        """Check shapes, finiteness, time and labels; raise :class:`ValidationError` naming the field and frame."""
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
            raise ValidationError(f"non-finite value {s[frame, col]!r}", file=src,
                                  field=f"states[{STATE_FEATURES[col]}]", frame=frame, expected="a finite number")
        t = self.t
        if not isinstance(t, np.ndarray) or t.shape != (n,):
            raise ValidationError(f"t has shape {getattr(t, 'shape', None)}", file=src, field="t", expected=f"({n},)")
        if not np.isfinite(t).all():
            frame = int(np.flatnonzero(~np.isfinite(t))[0])
            raise ValidationError("non-finite time", file=src, field="t", frame=frame, expected="a finite number")
        dt = np.diff(t)
        if (dt <= 0).any():
            frame = int(np.flatnonzero(dt <= 0)[0]) + 1
            raise ValidationError(f"time {t[frame]!r} s does not increase (previous {t[frame - 1]!r} s)",
                                  file=src, field="t", frame=frame, expected="strictly increasing time")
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
        if self.scene is not None and not isinstance(self.scene, dict):
            raise ValidationError("scene is not a mapping", file=src, field="scene", expected="a scene dict")
        return self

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
        if self.scene is not None:
            arrays["scene_json"] = np.array(json.dumps(self.scene, sort_keys=True))
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path) -> Demonstration:
        """Load a ``.npz`` demonstration (or a ``.csv`` via :meth:`from_csv`) and validate it."""
        path = Path(path)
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
        demo = cls(
            states=np.asarray(data["states"]),
            t=np.asarray(data["t"]),
            labels=None if labels is None else labels.astype(np.int64),
            image=data.get("image"),
            scene=json.loads(str(data["scene_json"])) if "scene_json" in data else None,
            meta=json.loads(str(data["meta_json"])) if "meta_json" in data else {},
            source=str(path),
        )
        return demo.validate()

    # ---------------------------------------------------------------- CSV I/O
    @classmethod
    def from_csv(cls, path: str | Path, *, image: np.ndarray | None = None,
                 scene: dict[str, Any] | None = None, rate_hz: float = 10.0) -> Demonstration:
        """Load a recording from CSV with a header naming the 26 :data:`STATE_FEATURES` columns.

        Optional columns: ``t`` (s; otherwise frames are spaced at ``rate_hz``) and ``label`` (a therblig
        short code such as ``TE`` or an integer). Extra columns are ignored (and logged).
        """
        path = Path(path)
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
                   meta={"source_format": "csv"}, source=str(path)).validate()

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
