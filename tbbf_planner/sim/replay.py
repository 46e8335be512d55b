"""The offline HTML replay of a simulation: :func:`write_replay`.

A Meshcat recording (``MeshcatVisualizer.StartRecording`` before the run) is published as an animation
and written with ``Meshcat.StaticHtml()`` as one self-contained page (three.js and every mesh inlined): it
opens in a browser without a network and plays the run.

The page's default camera frames the work: :func:`replay_camera` places it in front of the robot, above
and to the side, and pulls it back until the table top and the robot's working height fit Meshcat's
default 75° vertical field of view at a 4:3 aspect (a wider window shows more at the sides). Without it
Meshcat's stock camera shows the robot and table in about a fifth of the view.

Light at load time (numpy); pydrake is only used through the objects handed in.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

__all__ = ["replay_camera", "write_replay", "ROBOT_HEIGHT", "VIEW_DIRECTION"]

log = logging.getLogger(__name__)

#: m: the height above the table the framed volume reaches over the robot's base (a Panda reaching up
#: stands about 0.9 m above its base).
ROBOT_HEIGHT = 0.9
#: m: the half size of the robot's base column the framed volume includes around the base (W origin).
BASE_HALF_SIZE = 0.15
#: direction from the framed volume's centre to the camera in W (in front of the robot, to its left
#: side seen from the robot, above); normalised when used.
VIEW_DIRECTION = (1.0, 0.5, 0.6)
#: Meshcat's default camera: vertical field of view, deg, and the aspect ratio the framing assumes.
VFOV_DEG = 75.0
ASPECT = 4.0 / 3.0
#: fraction of the half field of view the framed volume may fill (the rest is a margin).
FILL = 0.92


def _framed_points(scene) -> np.ndarray:
    """Corners (m, in W) of what the camera must show: the table top, the objects' tops, the robot's
    base column up to :data:`ROBOT_HEIGHT`."""
    x0, x1, y0, y1 = scene.table.bounds_xy
    pts = [(x, y, 0.0) for x in (x0, x1) for y in (y0, y1)]
    b = BASE_HALF_SIZE
    pts += [(x, y, z) for x in (-b, b) for y in (-b, b) for z in (0.0, ROBOT_HEIGHT)]
    for o in scene.objects:
        X = np.asarray(o.X_WO, dtype=float)
        pts.append((X[0, 3], X[1, 3], X[2, 3] + float(o.spec.height)))
    return np.asarray(pts, dtype=float)


def _fit_axis(a: np.ndarray, b: np.ndarray, tan_half: float) -> tuple[float, float]:
    """The camera's ``(a_c, b_c)`` in one image axis: ``a`` the points' coordinates across the view,
    ``b`` along it. The most forward ``b_c`` with every point inside ``|a - a_c| <= tan_half (b - b_c)``;
    ``a_c`` centres the points between the two edges of the view."""
    left = float(np.min(b - a / tan_half))
    right = float(np.min(b + a / tan_half))
    return tan_half * (right - left) / 2.0, (left + right) / 2.0


def replay_camera(scene) -> tuple[np.ndarray, np.ndarray]:
    """The replay's default camera for ``scene``: ``(p_WC, p_WT)``, the camera's position and the point
    it looks at (m, in W, z up).

    The camera looks along ``-VIEW_DIRECTION``. Across and up the view it is placed so the framed points
    (:func:`_framed_points`) are centred; along the view, as close as it can be with every point within
    :data:`FILL` of the half field of view, vertically (:data:`VFOV_DEG`) and horizontally (at
    :data:`ASPECT`). The target is on the view axis, at the depth of the framed volume's centre.
    """
    pts = _framed_points(scene)
    d = np.asarray(VIEW_DIRECTION, dtype=float)
    d /= np.linalg.norm(d)
    fwd = -d
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    tan_v = math.tan(math.radians(VFOV_DEG) / 2.0) * FILL
    tan_h = tan_v * ASPECT
    along = pts @ fwd
    a_c, b_h = _fit_axis(pts @ right, along, tan_h)
    e_c, b_v = _fit_axis(pts @ up, along, tan_v)
    b_c = min(b_h, b_v)  # the binding axis; the other keeps slack, still centred
    p_WC = a_c * right + e_c * up + b_c * fwd
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    p_WT = p_WC + max(float((centre - p_WC) @ fwd), 0.1) * fwd
    return p_WC, p_WT


def write_replay(meshcat, visualizer, scene, path: str | Path) -> Path:
    """Publish ``visualizer``'s recording, set the default camera (:func:`replay_camera`) and write the
    page to ``path`` (atomically). Returns the written path.

    Args:
        meshcat: the ``pydrake.geometry.Meshcat`` the visualizer draws into.
        visualizer: the ``MeshcatVisualizer`` that recorded the run (``StartRecording`` before it).
        scene: the :class:`~tbbf_planner.scene.Scene` simulated (for the framing).
        path: the HTML file to write.
    """
    from tbbf_planner.io import atomic_write_bytes

    visualizer.PublishRecording()
    p_WC, p_WT = replay_camera(scene)
    meshcat.SetCameraPose(p_WC, p_WT)
    log.debug("replay camera at %s looking at %s", np.round(p_WC, 3), np.round(p_WT, 3))
    return atomic_write_bytes(path, meshcat.StaticHtml().encode("utf-8"))
