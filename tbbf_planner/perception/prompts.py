"""Keyframe prompts: where the hand was at each Grasp, Use and Release, seen in the demonstration image.

For every segment of those therbligs the keyframe is the frame where the TCP is lowest in the segment
(the hand closed on the object, pressed onto the target, set the object down). Its TCP position
``p_WE`` is projected into the image through the camera's intrinsics and the hand-eye calibration
(``X_WC = X_WB X_BC``): the paper's H · G(S, k). The prompt keeps both: the pixel, and the position on
the table (x, y of W) under the hand, which is what selects the object among the masks (the object is
under the hand; the hand itself is above the object's top, so its pixel lies off the object's top face
by its height's parallax).

Nothing here reads the scene's objects: only the states, the segments and the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbbf_planner.camera import Camera, project_points
from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Segment, Therblig

__all__ = ["PROMPT_THERBLIGS", "Prompt", "keyframe_prompts"]

#: the therbligs whose keyframes prompt an object mask
PROMPT_THERBLIGS = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)


@dataclass(frozen=True)
class Prompt:
    """One keyframe prompt.

    Attributes:
        segment: index of the segment in the demonstration's segment list.
        therblig: its therblig.
        frame: the keyframe (lowest TCP in the segment).
        p_WE: (3,) TCP position at the keyframe, m in W.
        uv: (2,) its pixel in the demonstration image (NaN if behind the camera).
        obj: the object the segment's label names (None if unlabelled); a name, not a pose.
        contact_force: the largest wrist |F_z| (N) in the segment, when the wrench was given (None
            otherwise): a Use or Release that touched its target (the RGB-only path reads heights from it).
    """

    segment: int
    therblig: Therblig
    frame: int
    p_WE: tuple[float, float, float]
    uv: tuple[float, float]
    obj: str | None
    contact_force: float | None = None

    def to_dict(self) -> dict:
        return {"segment": self.segment, "therblig": self.therblig.code, "frame": self.frame,
                "p_WE": list(self.p_WE), "uv": list(self.uv), "object": self.obj,
                "contact_force": self.contact_force}


def keyframe_prompts(p_WE: np.ndarray, segments: list[Segment], camera: Camera,
                     X_WB: np.ndarray | None = None, wrench_E: np.ndarray | None = None) -> list[Prompt]:
    """The prompts of every Grasp, Use and Release segment (module docstring).

    Args:
        p_WE: (n, 3) TCP positions of the demonstration, m in W.
        segments: its segments (half-open frame ranges).
        camera: the demonstration camera (intrinsics, hand-eye calibration ``X_BC``).
        X_WB: pose of the robot base in W (identity by default).
        wrench_E: (n, 6) wrist force and torque (optional): fills ``Prompt.contact_force``.

    Raises:
        ValidationError: a segment outside the states, or no Grasp / Use / Release segment at all.
    """
    p = np.asarray(p_WE, dtype=np.float64)
    n = len(p)
    X_WB = np.eye(4) if X_WB is None else np.asarray(X_WB, dtype=np.float64)
    X_CW = np.linalg.inv(X_WB @ camera.X_BC)
    out = []
    for i, seg in enumerate(segments):
        if seg.therblig not in PROMPT_THERBLIGS:
            continue
        if not 0 <= seg.start < seg.stop <= n:
            raise ValidationError(f"segment {i} covers frames [{seg.start}, {seg.stop})", field=f"segments[{i}]",
                                  therblig=seg.therblig.code, expected=f"a frame range inside 0..{n}")
        k = seg.start + int(np.argmin(p[seg.start:seg.stop, 2]))
        uv = project_points(camera.K, X_CW, p[k])
        force = None if wrench_E is None else float(np.max(np.abs(np.asarray(wrench_E)[seg.start:seg.stop, 2])))
        out.append(Prompt(i, seg.therblig, k, tuple(float(v) for v in p[k]), (float(uv[0]), float(uv[1])), seg.obj,
                          force))
    if not out:
        raise ValidationError("the demonstration has no Grasp, Use or Release segment", field="segments",
                              expected="segments (labels) with at least one G, U or RL")
    return out
