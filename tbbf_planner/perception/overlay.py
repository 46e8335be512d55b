"""The overlay PNG of a registration: the demonstration image and the new image side by side, with every
candidate's mask outline, the task objects' boxes, fitted footprints (drawn on the plane of their top
face), the keyframe prompts, and a line from each object in the demonstration to where it was found.

Colours: task objects green (ambiguous orange, with every tied candidate), obstacles grey, prompts red
(Grasp), blue (Use), magenta (Release).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.perception.planar import View
from tbbf_planner.perception.result import ObjectStatus, Registration

__all__ = ["overlay_image", "save_overlay"]

_GREEN, _ORANGE, _GREY = (40, 220, 40), (255, 150, 0), (150, 150, 150)
_PROMPT = {"G": (230, 30, 30), "U": (40, 90, 255), "RL": (220, 0, 220)}


def _footprint_px(view: View, fp: dict, height: float) -> np.ndarray:
    import math

    c, s = math.cos(fp["yaw"]), math.sin(fp["yaw"])
    if fp["kind"] == "box":
        a, b = fp["length"] / 2, fp["width"] / 2
        loc = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
    else:
        t = np.linspace(0, 2 * math.pi, 32, endpoint=False)
        loc = fp["radius"] * np.stack([np.cos(t), np.sin(t)], axis=1)
    xy = loc @ np.array([[c, s], [-s, c]]) + [fp["x"], fp["y"]]
    p_W = np.c_[xy, np.full(len(xy), height)]
    from tbbf_planner.camera import project_points

    return project_points(view.camera.K, np.linalg.inv(view.X_WC), p_W)


def _outline(img: np.ndarray, mask: np.ndarray, color) -> None:
    import cv2

    cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, cs, -1, color, 1)


def overlay_image(reg: Registration) -> np.ndarray:
    """The overlay as an RGB uint8 image (2W × H)."""
    import cv2

    if reg.segmentations is None:
        raise ValueError("the registration carries no segmentations (a loaded result): nothing to draw")
    seg_d, seg_n = reg.segmentations
    left, right = seg_d.view.rgb.copy(), seg_n.view.rgb.copy()
    for c in seg_d.candidates:
        _outline(left, c.mask, _GREY)
    for c in seg_n.candidates:
        _outline(right, c.mask, _GREY)
    W = left.shape[1]
    canvas = np.concatenate([left, right], axis=1)
    for o in reg.objects:
        for p in o.prompts:
            if np.isfinite(p["uv"]).all():
                cv2.circle(canvas, (int(round(p["uv"][0])), int(round(p["uv"][1]))), 4,
                           _PROMPT.get(p["therblig"], (255, 0, 0)), -1)
        if o.demo_pose is None:
            continue
        color = _GREEN if o.status == ObjectStatus.OK else _ORANGE
        d = seg_d.candidates[o.demo_candidate]
        x0, y0, x1, y1 = d.bbox_px
        cv2.rectangle(canvas, (x0, y0), (x1 - 1, y1 - 1), color, 1)
        fp = _footprint_px(seg_d.view, o.demo_pose.footprint, o.demo_pose.height)
        cv2.polylines(canvas, [np.round(fp).astype(np.int32)], True, color, 1, cv2.LINE_AA)
        cv2.putText(canvas, o.name, (x0, max(10, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.38, color, 1, cv2.LINE_AA)
        if o.new_pose is None:
            continue
        poses = [(o.candidate, o.new_pose.footprint, o.new_pose.height)]
        poses += [(a["candidate"], a["pose"]["footprint"], a["pose"]["height"]) for a in o.alternatives if "pose" in a]
        for ci, fpd, h in poses:
            c = seg_n.candidates[ci]
            x0n, y0n, x1n, y1n = c.bbox_px
            cv2.rectangle(canvas, (W + x0n, y0n), (W + x1n - 1, y1n - 1), color, 1)
            fpn = _footprint_px(seg_n.view, fpd, h) + [W, 0]
            cv2.polylines(canvas, [np.round(fpn).astype(np.int32)], True, color, 1, cv2.LINE_AA)
            cv2.putText(canvas, o.name, (W + x0n, max(10, y0n - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.38, color, 1,
                        cv2.LINE_AA)
            cv2.line(canvas, (int((x0 + x1) / 2), int((y0 + y1) / 2)), (W + int((x0n + x1n) / 2), int((y0n + y1n) / 2)),
                     color, 1, cv2.LINE_AA)
    return canvas


def save_overlay(reg: Registration, path: str | Path) -> Path:
    """Write :func:`overlay_image` as a PNG."""
    import cv2

    ok, buf = cv2.imencode(".png", overlay_image(reg)[:, :, ::-1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes(), overwrite=True)
