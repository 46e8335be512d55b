"""The one robot description of the project: which URDF, and the data added on top of it.

Reads ``models/panda/robot.yaml`` and locates the published Franka Panda URDF of the PyPI distribution
``example-robot-data`` through :mod:`importlib.metadata` (no hard-coded site-packages path). Both the
Pinocchio model (:mod:`tbbf_planner.robot.kinematics`) and the Drake plant
(:mod:`tbbf_planner.robot.drake_plant`) are built from the :class:`RobotDescription` returned here, so
they see the same file, the same TCP offset ``X_HE`` and the same locked finger opening.

Only numpy and yaml (:mod:`tbbf_planner.yaml_io`) are imported here.
"""

from __future__ import annotations

import functools
import importlib.metadata
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ModelError
from tbbf_planner.yaml_io import load_yaml

__all__ = ["MODELS_DIR", "ROBOT_YAML", "RobotDescription", "load_description", "rpy_to_matrix"]

log = logging.getLogger(__name__)

#: ``models/`` at the repository root (the package is used from an editable install).
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
#: Default robot description file.
ROBOT_YAML = MODELS_DIR / "panda" / "robot.yaml"


def rpy_to_matrix(rpy) -> np.ndarray:
    """Rotation ``R (3, 3)`` from URDF roll-pitch-yaw ``rpy (3,)`` rad (``R = Rz(y) Ry(p) Rx(r)``)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class RobotDescription:
    """Where the robot's URDF is and what the project adds to it.

    Attributes:
        urdf_path: absolute path of the URDF file.
        ros_package: package name the URDF's ``package://`` URIs use (``example-robot-data``).
        package_path: folder that ``ros_package`` maps to (give it to Drake's ``PackageMap``).
        distribution, distribution_version: the PyPI distribution that ships the file.
        base_link, flange_link, hand_link: link names of the base B, the flange and the hand H.
        arm_joints: the 7 arm joint names, in order.
        finger_joints: the 2 prismatic finger joint names.
        tcp_name: name of the TCP frame E added to both models (``"tcp"``).
        tcp_parent: link the TCP is fixed to (``hand_link``).
        X_HE: ``(4, 4)`` pose of the TCP E in its parent link H (m).
        finger_opening: ``float`` m per finger at which the fingers are locked in the 7-DoF model.
        q_nominal: ``(7,)`` rad, nominal posture (IK null-space attractor, Drake default).
        source: the yaml file this was read from.
    """

    urdf_path: Path
    ros_package: str
    package_path: Path
    distribution: str
    distribution_version: str
    base_link: str
    flange_link: str
    hand_link: str
    arm_joints: tuple[str, ...]
    finger_joints: tuple[str, ...]
    tcp_name: str
    tcp_parent: str
    X_HE: np.ndarray
    finger_opening: float
    q_nominal: np.ndarray
    source: Path

    @staticmethod
    def load(path: str | Path | None = None) -> "RobotDescription":
        """Read a robot description yaml (default ``models/panda/robot.yaml``); cached per path."""
        return load_description(path)


def _locate_package(distribution: str, package_dir: str, file: str, yaml_path: Path) -> tuple[Path, Path, str]:
    """``(urdf_path, package_path, version)`` of ``file`` under ``package_dir`` of an installed distribution."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelError(
            f"the Python distribution '{distribution}' that ships the robot URDF is not installed",
            file=yaml_path, field="urdf.distribution", expected=f"'pip install {distribution}'",
        ) from exc
    candidates = [Path(dist.locate_file(package_dir))]
    # Fallback for layouts where the distribution's root is not where its data went.
    candidates += [Path(p) / package_dir for p in sys.path if p]
    for package_path in candidates:
        urdf = package_path / file
        if urdf.is_file():
            return urdf.resolve(), package_path.resolve(), dist.version
    raise ModelError(
        f"'{file}' not found in distribution '{distribution}' {dist.version}",
        file=yaml_path, field="urdf.file", expected=f"a file under <site-packages>/{package_dir}",
    )


def _get(raw: dict, key: str, yaml_path: Path, kind: type | tuple[type, ...] = object):
    node = raw
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ModelError("missing entry", file=yaml_path, field=key)
        node = node[part]
    if not isinstance(node, kind):
        raise ModelError(f"wrong type {type(node).__name__}", file=yaml_path, field=key,
                         expected=getattr(kind, "__name__", str(kind)))
    return node


def _vector(raw: dict, key: str, n: int, yaml_path: Path) -> np.ndarray:
    value = _get(raw, key, yaml_path, list)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError("not a list of numbers", file=yaml_path, field=key, expected=f"{n} numbers") from exc
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ModelError(f"got {value!r}", file=yaml_path, field=key, expected=f"{n} finite numbers")
    return arr


@functools.lru_cache(maxsize=8)
def _load_cached(path: Path) -> RobotDescription:
    if not path.is_file():
        raise ModelError("robot description file not found", file=path)
    raw = load_yaml(path, error=ModelError)
    if not isinstance(raw, dict):
        raise ModelError("top level is not a mapping", file=path)
    urdf_path, package_path, version = _locate_package(
        _get(raw, "urdf.distribution", path, str), _get(raw, "urdf.package_dir", path, str),
        _get(raw, "urdf.file", path, str), path,
    )
    arm = tuple(_get(raw, "arm_joints", path, list))
    fingers = tuple(_get(raw, "finger_joints", path, list))
    if len(arm) != 7 or not all(isinstance(a, str) for a in arm):
        raise ModelError(f"got {arm!r}", file=path, field="arm_joints", expected="7 joint names")
    if len(fingers) != 2 or not all(isinstance(a, str) for a in fingers):
        raise ModelError(f"got {fingers!r}", file=path, field="finger_joints", expected="2 joint names")
    X_HE = np.eye(4)
    X_HE[:3, :3] = rpy_to_matrix(_vector(raw, "tcp.rpy", 3, path))
    X_HE[:3, 3] = _vector(raw, "tcp.xyz", 3, path)
    X_HE.setflags(write=False)
    opening = float(_get(raw, "finger_opening", path, (int, float)))
    if not 0.0 <= opening <= 0.04:
        raise ModelError(f"got {opening}", file=path, field="finger_opening", expected="0 <= m <= 0.04")
    q_nominal = _vector(raw, "q_nominal", 7, path)
    q_nominal.setflags(write=False)
    desc = RobotDescription(
        urdf_path=urdf_path,
        ros_package=_get(raw, "urdf.ros_package", path, str),
        package_path=package_path,
        distribution=_get(raw, "urdf.distribution", path, str),
        distribution_version=version,
        base_link=_get(raw, "base_link", path, str),
        flange_link=_get(raw, "flange_link", path, str),
        hand_link=_get(raw, "hand_link", path, str),
        arm_joints=arm,
        finger_joints=fingers,
        tcp_name=_get(raw, "tcp.name", path, str),
        tcp_parent=_get(raw, "tcp.parent", path, str),
        X_HE=X_HE,
        finger_opening=opening,
        q_nominal=q_nominal,
        source=path,
    )
    tested = str(raw.get("urdf", {}).get("tested_version", ""))
    if tested and tested != version:
        log.warning("robot description: %s %s installed, model card tested with %s",
                    desc.distribution, version, tested)
    log.debug("robot description: %s", urdf_path)
    return desc


def load_description(path: str | Path | None = None) -> RobotDescription:
    """Read a robot description yaml (default :data:`ROBOT_YAML`) and locate its URDF.

    Raises:
        ModelError: the file is missing or malformed (names the field), or the URDF's distribution or
            file is not installed.
    """
    return _load_cached(Path(path).resolve() if path is not None else ROBOT_YAML)
