"""The timed pieces end to end: output samples, segments in sample indices, gripper events in time, and
the Use pieces' contact wrench feed-forward."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.timing.config import TimingConfig
from tbbf_planner.timing.pieces import Piece
from tbbf_planner.trajectory import GripperEvent, JointPath

__all__ = ["Samples", "sample_pieces", "segments_in_samples", "events_in_time", "use_contact_wrench"]


@dataclass(frozen=True)
class Samples:
    """The pieces sampled at the output rate.

    Attributes:
        starts: s, each piece's start time.
        duration: s, the sum of the (slowed) pieces.
        t: ``(M,)`` s, from 0 to ``duration`` at the output rate (the last sample at ``duration``).
        q, dq, ddq: ``(M, 7)`` at ``t``.
        segment: ``(M,)``, the path's segment index of each sample.
        piece: ``(M,)``, the piece index of each sample.
    """

    starts: list[float]
    duration: float
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    segment: np.ndarray
    piece: np.ndarray


def sample_pieces(pieces: list[Piece], rate_hz: float) -> Samples:
    """Place the pieces end to end and sample them every ``1 / rate_hz`` s."""
    t0 = 0.0
    starts = []
    for p in pieces:
        starts.append(t0)
        t0 += p.duration * p.scale
    total = t0
    dt = 1.0 / rate_hz
    t_out = np.arange(0.0, total + 0.5 * dt, dt)
    if t_out[-1] < total - 1e-9:
        t_out = np.append(t_out, total)
    t_out[-1] = total
    Q = np.empty((t_out.size, 7))
    DQ = np.empty_like(Q)
    DDQ = np.empty_like(Q)
    seg_of = np.empty(t_out.size, dtype=np.int64)
    piece_of = np.clip(np.searchsorted(np.array(starts), t_out, side="right") - 1, 0, len(pieces) - 1)
    for j, p in enumerate(pieces):
        m = piece_of == j
        if m.any():
            Q[m], DQ[m], DDQ[m] = p.eval(t_out[m] - starts[j])
            seg_of[m] = p.segment
    return Samples(starts, total, t_out, Q, DQ, DDQ, seg_of, piece_of)


def segments_in_samples(path: JointPath, samples: Samples) -> tuple[Segment, ...]:
    """The path's segments with ``start/stop`` in sample indices (a segment with no sample is dropped)."""
    out = []
    for j, s in enumerate(path.segments):
        idx = np.flatnonzero(samples.segment == j)
        if idx.size:
            out.append(Segment(s.therblig, int(idx[0]), int(idx[-1]) + 1, s.obj))
    return tuple(out)


def events_in_time(pieces: list[Piece], samples: Samples) -> tuple[GripperEvent, ...]:
    """The gripper events, each at the start of its dwell piece (s)."""
    return tuple(GripperEvent(samples.starts[j], p.gripper.action, p.gripper.obj)
                 for j, p in enumerate(pieces) if p.method == "gripper-dwell" and p.gripper is not None)


def use_contact_wrench(path: JointPath, pieces: list[Piece], samples: Samples, cfg: TimingConfig) -> np.ndarray:
    """The contact part of the demonstrated wrench during each Use piece, on the output samples (zero
    elsewhere), ``(M, 6)``.

    The recorded wrench also holds the payload's weight and the sensor's bias; both are what it reads
    just before the tool touches, so the contact part is the wrench minus its value at the piece's
    start (the tool is in the air there: the labelled start of the segment, or the piece's if earlier),
    low-passed over ``contact_filter_s`` and zeroed below ``contact_force_min`` N.
    """
    t_out, piece_of, starts = samples.t, samples.piece, samples.starts
    W = np.zeros((t_out.size, 6))
    dt = 1.0 / cfg.output_rate_hz
    for j, p in enumerate(pieces):
        if p.seg.therblig is not Therblig.USE or p.method != "demo-timing":
            continue
        a, b = p.knots
        tk = (path.t_demo[a:b + 1] - path.t_demo[a]) / cfg.use_speed_scale * p.scale
        # a boundary moved to a slow knot can sit in the press itself (the tool slows down as it meets
        # the surface), where subtracting the wrench would remove part of the contact: hence the earlier
        # of the two starts
        wk = path.wrench_W[a:b + 1] - path.wrench_W[min(a, p.seg.start)]
        m = piece_of == j
        if not m.any() or tk[-1] <= 0:
            continue
        ts = t_out[m] - starts[j]
        w = np.stack([np.interp(ts, tk, wk[:, c]) for c in range(6)], 1)
        w = gaussian_filter1d(w, max(cfg.contact_filter_s / dt, 1e-3), axis=0, mode="nearest")
        w[np.linalg.norm(w[:, :3], axis=1) < cfg.contact_force_min] = 0.0
        W[m] = w
    return W
