"""Keyframe prompts: where the hand was at each Grasp, Use and Release, seen in the demonstration image.

For every segment of those therbligs the keyframe is the frame where the TCP is lowest in the segment
(the hand closed on the object, pressed onto the target, set the object down). Its TCP position
``p_WE`` is projected into the image through the camera's intrinsics and the hand-eye calibration
(``X_WC = X_WB X_BC``): the paper's H · G(S, k). The prompt keeps both: the pixel, and the position on
the table (x, y of W) under the hand, which is what selects the object among the masks (the object is
under the hand; the hand itself is above the object's top, so its pixel lies off the object's top face
by its height's parallax).

A Use or a Release done while the hand holds something (a Grasp before it, no Release between) acts where
the held tool acts, not under the hand: a spoon held by its middle scoops in a bowl beside the object the
hand is over. :func:`held_tool_prompts` moves such a prompt to the tool's working point: the tool's extent
as the demonstration image shows it (the box or cylinder of the Grasp-selected candidate's top-face
footprint, from the table up to its top) is fixed in the hand at the Grasp keyframe and carried by the
hand's motion to the prompt's keyframe (the demonstration's own TCP poses ``X_WE``, position and
orientation), and its lowest points (those within :data:`LOWEST_TOL` of the lowest, grouped into the
tool's ends along its axis, each end their mean) are where it may act: the prompt is the end farthest
from the hand, and every end is kept (``Prompt.ends``): a spoon held level by its middle shows two, and
each selects what lies under it (the registration reports an ambiguity where they select different
objects). The hand's own position stays in ``Prompt.tcp`` and ``Prompt.made`` says how the point was made.

Nothing here reads the scene's objects: only the states, the segments, the camera and (for a held tool)
the demonstration image's perceived footprints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbbf_planner.camera import Camera, project_points
from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Segment, Therblig

__all__ = ["PROMPT_THERBLIGS", "LOWEST_TOL", "Prompt", "keyframe_prompts", "pose_matrix", "tool_points",
           "carried_tool", "grasped_tools", "held_tool_prompts", "held_grasps"]

#: the therbligs whose keyframes prompt an object mask
PROMPT_THERBLIGS = (Therblig.GRASP, Therblig.USE, Therblig.RELEASE)
#: m: a held tool's points this close above its lowest one make its lowest point (their mean)
LOWEST_TOL = 0.005
#: points on a cylindrical tool's rim (top and bottom each)
_RIM_POINTS = 24
#: m: lowest points of a held tool further apart than this along its axis are two of its ends
_END_GAP = 0.03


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
        rvec_WE: (3,) the hand's orientation at the keyframe (rotation vector), when the states gave it.
        made: how ``p_WE`` was made: ``"hand"`` (the TCP) or ``"held_tool"`` (the lowest point of the
            tool the hand holds, :func:`held_tool_prompts`; ``p_WE[2]`` is then that point's height).
        tcp: with ``made == "held_tool"``, the TCP position at the keyframe (``p_WE`` of the hand).
        tool: with ``made == "held_tool"``: the demonstration candidate of the held tool and the frame of
            the Grasp keyframe it was carried from.
        ends: with ``made == "held_tool"``: the tool's lowest ends (:func:`carried_tool`), ``p_WE`` the
            first (the farthest from the hand); each may be where the tool acts.
    """

    segment: int
    therblig: Therblig
    frame: int
    p_WE: tuple[float, float, float]
    uv: tuple[float, float]
    obj: str | None
    contact_force: float | None = None
    rvec_WE: tuple[float, float, float] | None = None
    made: str = "hand"
    tcp: tuple[float, float, float] | None = None
    tool: tuple[int, int] | None = None
    ends: tuple[tuple[float, float, float], ...] = ()

    @property
    def hand_xyz(self) -> tuple[float, float, float]:
        """The TCP position at the keyframe (``tcp`` for a held tool's prompt, else ``p_WE``)."""
        return self.p_WE if self.tcp is None else self.tcp

    def to_dict(self) -> dict:
        out = {"segment": self.segment, "therblig": self.therblig.code, "frame": self.frame,
               "p_WE": list(self.p_WE), "uv": list(self.uv), "object": self.obj,
               "contact_force": self.contact_force, "made": self.made}
        if self.made != "hand":
            out.update(tcp=list(self.tcp), tool_candidate=self.tool[0], tool_grasp_frame=self.tool[1],
                       ends=[list(e) for e in self.ends])
        return out


def keyframe_prompts(p_WE: np.ndarray, segments: list[Segment], camera: Camera,
                     X_WB: np.ndarray | None = None, wrench_E: np.ndarray | None = None,
                     rvec_WE: np.ndarray | None = None) -> list[Prompt]:
    """The prompts of every Grasp, Use and Release segment (module docstring).

    Args:
        p_WE: (n, 3) TCP positions of the demonstration, m in W.
        segments: its segments (half-open frame ranges).
        camera: the demonstration camera (intrinsics, hand-eye calibration ``X_BC``).
        X_WB: pose of the robot base in W (identity by default).
        wrench_E: (n, 6) wrist force and torque (optional): fills ``Prompt.contact_force``.
        rvec_WE: (n, 3) the TCP's orientation (rotation vectors; optional): fills ``Prompt.rvec_WE``, which
            :func:`held_tool_prompts` needs.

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
        rv = None if rvec_WE is None else tuple(float(v) for v in np.asarray(rvec_WE, dtype=np.float64)[k])
        out.append(Prompt(i, seg.therblig, k, tuple(float(v) for v in p[k]), (float(uv[0]), float(uv[1])), seg.obj,
                          force, rv))
    if not out:
        raise ValidationError("the demonstration has no Grasp, Use or Release segment", field="segments",
                              expected="segments (labels) with at least one G, U or RL")
    return out


def pose_matrix(p: np.ndarray, rvec: np.ndarray) -> np.ndarray:
    """(4, 4) pose from a position and a rotation vector (Rodrigues' formula)."""
    r = np.asarray(rvec, dtype=np.float64)
    th = float(np.linalg.norm(r))
    K = np.zeros((3, 3)) if th < 1e-12 else np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]]) / th
    X = np.eye(4)
    X[:3, :3] = np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K
    X[:3, 3] = np.asarray(p, dtype=np.float64)
    return X


def tool_points(kind: str, x: float, y: float, yaw: float, length: float, width: float, radius: float,
                height: float) -> np.ndarray:
    """(m, 3) points of a perceived object's extent in W: the corners (a box) or rim points (a cylinder) of
    its footprint, at the table (z = 0) and at its top (``height``)."""
    if kind == "cylinder" and radius > 0:
        a = np.linspace(0.0, 2.0 * np.pi, _RIM_POINTS, endpoint=False)
        xy = np.stack([x + radius * np.cos(a), y + radius * np.sin(a)], axis=1)
    else:
        c, s = np.cos(yaw), np.sin(yaw)
        u = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) * [length / 2.0, width / 2.0]
        xy = np.stack([x + c * u[:, 0] - s * u[:, 1], y + s * u[:, 0] + c * u[:, 1]], axis=1)
    z = np.repeat([0.0, float(height)], len(xy))
    return np.concatenate([np.tile(xy, (2, 1)), z[:, None]], axis=1)


def carried_tool(points_W: np.ndarray, X_WE_grasp: np.ndarray, X_WE_now: np.ndarray
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
    """A held tool's points carried by the hand: (the points at ``X_WE_now``, its lowest ends). The points
    are fixed in the hand at ``X_WE_grasp``. The lowest ends: the points within :data:`LOWEST_TOL` of the
    lowest, grouped along the tool's axis (its points' principal direction; a gap over :data:`_END_GAP`
    parts two groups), each group's mean, the one farthest from the hand first."""
    P = np.asarray(points_W, dtype=np.float64)
    M = X_WE_now @ np.linalg.inv(X_WE_grasp)
    Q = P @ M[:3, :3].T + M[:3, 3]
    low = Q[Q[:, 2] <= Q[:, 2].min() + LOWEST_TOL]
    axis = np.linalg.svd(Q - Q.mean(axis=0), full_matrices=False)[2][0]
    t = low @ axis
    order = np.argsort(t)
    groups, cur = [], [order[0]]
    for a, b in zip(order[:-1], order[1:]):
        if t[b] - t[a] > _END_GAP:
            groups.append(cur)
            cur = []
        cur.append(b)
    groups.append(cur)
    ends = [low[g].mean(axis=0) for g in groups]
    hand = X_WE_now[:3, 3]
    ends.sort(key=lambda e: -float(np.hypot(*(e[:2] - hand[:2]))))
    return Q, ends


def held_grasps(prompts: list[Prompt]) -> dict[int, Prompt]:
    """Prompt index -> the Grasp prompt whose object the hand holds at it, for every Use and Release prompt
    after a Grasp with no Release between (prompts in the segments' order)."""
    out: dict[int, Prompt] = {}
    held: Prompt | None = None
    for i in sorted(range(len(prompts)), key=lambda j: prompts[j].segment):
        q = prompts[i]
        if q.therblig is Therblig.GRASP:
            held = q
        elif held is not None:
            out[i] = held
            if q.therblig is Therblig.RELEASE:
                held = None
    return out


def grasped_tools(prompts: list[Prompt], chosen: list[int | None], candidates) -> dict[int, tuple[int, np.ndarray]]:
    """The ``tools`` of :func:`held_tool_prompts`: each Grasp prompt's segment -> the demonstration
    candidate it selects (``chosen``, one per prompt; ``candidates``: the demonstration view's, with
    ``footprint`` and ``height``) and its :func:`tool_points`. A candidate grasped before is left out (the
    image shows where it lay before its first Grasp), and so is one without a height."""
    tools, seen = {}, set()
    for p, c in zip(prompts, chosen):
        if p.therblig is not Therblig.GRASP or c is None or c in seen:
            continue
        seen.add(c)
        cand = next(k for k in candidates if k.index == c)
        f = cand.footprint
        if np.isfinite(cand.height) and cand.height > 0:
            tools[p.segment] = (c, tool_points(f.kind, f.x, f.y, f.yaw, f.length, f.width, f.radius, cand.height))
    return tools


def held_tool_prompts(prompts: list[Prompt], tools: dict[int, tuple[int, np.ndarray]],
                      X_WB: np.ndarray | None = None, camera: Camera | None = None) -> list[Prompt]:
    """``prompts`` with every Use and Release done holding a tool moved to the tool's lowest ends (module
    docstring; ``p_WE`` the first of ``ends``).

    Args:
        prompts: the keyframe prompts (with ``rvec_WE``; those without stay at the hand).
        tools: Grasp prompt's segment -> (the demonstration candidate it selects, that candidate's points
            from :func:`tool_points`); a Grasp not in it (nothing selected, no height) leaves its Uses and
            Releases at the hand.
        X_WB, camera: re-project the moved prompts' pixels (optional; without them ``uv`` is kept).
    """
    from dataclasses import replace

    out = list(prompts)
    X_CW = None if camera is None else np.linalg.inv((np.eye(4) if X_WB is None else X_WB) @ camera.X_BC)
    for i, g in held_grasps(prompts).items():
        p = prompts[i]
        if g.segment not in tools or p.rvec_WE is None or g.rvec_WE is None:
            continue
        cand, pts = tools[g.segment]
        _, ends = carried_tool(pts, pose_matrix(g.p_WE, g.rvec_WE), pose_matrix(p.p_WE, p.rvec_WE))
        uv = p.uv if X_CW is None else tuple(float(v) for v in project_points(camera.K, X_CW, ends[0]))
        out[i] = replace(p, p_WE=tuple(float(v) for v in ends[0]), uv=uv, made="held_tool", tcp=p.p_WE,
                         tool=(int(cand), int(g.frame)), ends=tuple(tuple(float(v) for v in e) for e in ends))
    return out

