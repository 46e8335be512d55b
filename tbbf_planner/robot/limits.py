"""Franka Panda limits (joint, Cartesian, gripper) from ``models/panda/limits.yaml``.

The numbers are Franka's published datasheet values (sources are cited in the yaml and in
``models/panda/README.md``). Only numpy and yaml (:mod:`tbbf_planner.yaml_io`) are imported here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ModelError
from tbbf_planner.robot.description import MODELS_DIR
from tbbf_planner.yaml_io import load_yaml

__all__ = ["LIMITS_YAML", "CartesianLimit", "GripperLimits", "PandaLimits"]

#: Default limits file.
LIMITS_YAML = MODELS_DIR / "panda" / "limits.yaml"

_N = 7


@dataclass(frozen=True)
class CartesianLimit:
    """Bounds on one Cartesian quantity: ``velocity_max`` (m/s or rad/s), ``acceleration_max``
    (m/s² or rad/s²), ``jerk_max`` (m/s³ or rad/s³)."""

    velocity_max: float
    acceleration_max: float
    jerk_max: float


@dataclass(frozen=True)
class GripperLimits:
    """Franka Hand: ``stroke`` m (total), ``finger_stroke`` m (per finger), ``finger_velocity_max`` m/s
    (per finger), grasping force ``force_continuous`` and ``force_max`` N."""

    stroke: float
    finger_stroke: float
    finger_velocity_max: float
    force_continuous: float
    force_max: float


@dataclass(frozen=True)
class PandaLimits:
    """Per-joint and Cartesian limits of the Panda. All joint arrays are read-only ``(7,)`` float64.

    Attributes:
        joint_names: the 7 arm joint names the arrays refer to, in order.
        q_min, q_max: ``(7,)`` rad, position limits.
        dq_max: ``(7,)`` rad/s; ``ddq_max``: rad/s²; ``dddq_max``: rad/s³ (symmetric bounds).
        tau_max: ``(7,)`` N·m; ``dtau_max``: ``(7,)`` N·m/s (symmetric bounds).
        translation, rotation, elbow: :class:`CartesianLimit` of the TCP's translation (m/s...),
            rotation (rad/s...) and the elbow (rad/s...).
        gripper: :class:`GripperLimits`.
        source: the file read, or ``None``.
    """

    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray
    tau_max: np.ndarray
    dtau_max: np.ndarray
    translation: CartesianLimit
    rotation: CartesianLimit
    elbow: CartesianLimit
    gripper: GripperLimits
    source: Path | None = None

    @staticmethod
    def load(path: str | Path | None = None) -> "PandaLimits":
        """Read and validate a limits yaml (default ``models/panda/limits.yaml``); cached per path.

        Raises:
            ModelError: the file is missing, not YAML, or an entry is missing / of the wrong length /
                not finite / of the wrong sign; the error names the field (e.g. ``joints.jerk_max``).
            ValidationError: ``path`` is not a str, Path or None.
        """
        from tbbf_planner._validate import check_type

        check_type(path, (str, Path, type(None)), "path", "a limits file path (str or Path) or None")
        return _load_cached(Path(path).resolve() if path is not None else LIMITS_YAML)

    def clip_q(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``q (..., 7)`` rad clipped into ``[q_min + margin, q_max - margin]``."""
        return np.clip(q, self.q_min + margin, self.q_max - margin)


# --- loading ----------------------------------------------------------------------------------------

_JOINT_FIELDS = {  # dataclass field -> yaml key under "joints"
    "q_min": "position_min",
    "q_max": "position_max",
    "dq_max": "velocity_max",
    "ddq_max": "acceleration_max",
    "dddq_max": "jerk_max",
    "tau_max": "torque_max",
    "dtau_max": "torque_rate_max",
}


def _node(raw, key: str, path: Path):
    node = raw
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ModelError("missing entry", file=path, field=key)
        node = node[part]
    return node


def _positive(raw, key: str, path: Path) -> float:
    value = _node(raw, key, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise ModelError(f"got {value!r}", file=path, field=key, expected="a finite number > 0")
    return float(value)


def _joint_vector(raw, key: str, path: Path, *, positive: bool) -> np.ndarray:
    value = _node(raw, key, path)
    ok = isinstance(value, list) and len(value) == _N and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    arr = np.asarray(value, dtype=float) if ok else None
    if not ok or not np.all(np.isfinite(arr)):
        raise ModelError(f"got {value!r}", file=path, field=key, expected=f"a list of {_N} finite numbers")
    if positive and np.any(arr <= 0):
        bad = int(np.argmax(arr <= 0))
        raise ModelError(f"entry {bad} is {arr[bad]}", file=path, field=f"{key}[{bad}]", expected="> 0")
    arr.setflags(write=False)
    return arr


def _cartesian(raw, key: str, path: Path) -> CartesianLimit:
    return CartesianLimit(**{f.name: _positive(raw, f"{key}.{f.name}", path) for f in fields(CartesianLimit)})


@functools.lru_cache(maxsize=8)
def _load_cached(path: Path) -> PandaLimits:
    if not path.is_file():
        raise ModelError("limits file not found", file=path)
    raw = load_yaml(path, error=ModelError)
    if not isinstance(raw, dict):
        raise ModelError("top level is not a mapping", file=path)
    names = _node(raw, "joints.names", path)
    if not (isinstance(names, list) and len(names) == _N and all(isinstance(n, str) for n in names)):
        raise ModelError(f"got {names!r}", file=path, field="joints.names", expected=f"{_N} joint names")
    arrays = {
        attr: _joint_vector(raw, f"joints.{key}", path, positive=attr not in ("q_min", "q_max"))
        for attr, key in _JOINT_FIELDS.items()
    }
    below = arrays["q_min"] >= arrays["q_max"]
    if np.any(below):
        j = int(np.argmax(below))
        raise ModelError(
            f"position_min[{j}] = {arrays['q_min'][j]} is not below position_max[{j}] = {arrays['q_max'][j]}",
            file=path, field=f"joints.position_min[{j}]", expected="position_min < position_max",
        )
    gripper = GripperLimits(**{f.name: _positive(raw, f"gripper.{f.name}", path) for f in fields(GripperLimits)})
    if gripper.force_continuous > gripper.force_max:
        raise ModelError("continuous force above maximum force", file=path, field="gripper.force_continuous",
                         expected="force_continuous <= force_max")
    if not np.isclose(gripper.stroke, 2.0 * gripper.finger_stroke):
        raise ModelError(f"stroke {gripper.stroke} is not twice finger_stroke {gripper.finger_stroke}",
                         file=path, field="gripper.stroke", expected="stroke = 2 * finger_stroke")
    return PandaLimits(
        joint_names=tuple(names),
        translation=_cartesian(raw, "cartesian.translation", path),
        rotation=_cartesian(raw, "cartesian.rotation", path),
        elbow=_cartesian(raw, "cartesian.elbow", path),
        gripper=gripper,
        source=path,
        **arrays,
    )
