"""A timed trajectory as a robot runs it: resampled at a fixed rate, checked against the limits it was
planned under, written as CSV or JSON.

``tbbf export OUT/ --format csv --rate 1000 -o traj.csv`` writes one row per control period (1 kHz for a
Franka's joint-position interface): ``t`` s, ``q_1..7`` rad, ``dq_1..7`` rad/s, ``ddq_1..7`` rad/s², and the
gripper command in force at that time (``gripper``: 1 closed, 0 open) with the object it holds. JSON has
the same columns as arrays plus the gripper events and the limits checked.

Before anything is written the resampled trajectory is checked against the limits its hand-off record
names (:mod:`tbbf_planner.handoff`; the datasheet's when there is none): joint positions inside their
range, speeds, accelerations and jerks (finite differences of the resampled accelerations) within their
bounds. A violation is an :class:`ExportError` naming the joint, the time and the ratio; nothing is written.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import atomic_write_bytes

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaLimits
    from tbbf_planner.trajectory import TimedTrajectory

__all__ = ["ExportError", "Resampled", "check_limits", "export_trajectory", "resample"]

FORMATS = ("csv", "json")
#: relative slack of the check (the retiming verifies its own samples to 1e-3)
TOLERANCE = 1e-3


class ExportError(ValidationError):
    """The trajectory breaks a limit it was planned under: it is not exported."""


@dataclass(frozen=True)
class Resampled:
    """A trajectory at a fixed rate: ``t (K,)``, ``q, dq, ddq (K, 7)``, ``gripper (K,)`` (1 closed),
    ``held (K,)`` (the object the closed gripper holds, '' when open)."""

    rate_hz: float
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    gripper: np.ndarray
    held: list[str]


def resample(traj: TimedTrajectory, rate_hz: float) -> Resampled:
    """``traj`` at ``rate_hz`` (the last sample at its end time)."""
    if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 10_000.0):
        raise ValidationError(f"got {rate_hz!r}", field="--rate", expected="a rate in Hz between 1 and 10000")
    n = int(np.floor(traj.duration * rate_hz + 1e-9)) + 1
    t = traj.t[0] + np.arange(n) / rate_hz
    if t[-1] < traj.t[-1] - 1e-12:
        t = np.r_[t, traj.t[-1]]
    q, dq, ddq = traj.at(t)
    gripper = np.zeros(t.size, dtype=np.int8)
    held = [""] * t.size
    for e in sorted(traj.events, key=lambda e: e.at):
        k = int(np.searchsorted(t, e.at - 1e-12))
        gripper[k:] = 1 if e.action == "close" else 0
        for j in range(k, t.size):
            held[j] = e.obj if e.action == "close" else ""
    return Resampled(float(rate_hz), t, q, dq, ddq, gripper, held)


def check_limits(r: Resampled, limits: PandaLimits) -> list[dict[str, Any]]:
    """The limits ``r`` breaks: per family and joint, the worst time and its ratio to the limit (a position
    outside its range has a ratio above 1 by how far it is out, in units of the range)."""
    out = []
    span = limits.q_max - limits.q_min
    pos = np.maximum((limits.q_min - r.q) / span, (r.q - limits.q_max) / span) + 1.0
    jerk = np.diff(r.ddq, axis=0) * r.rate_hz if r.t.size > 1 else np.zeros((0, 7))
    for family, ratio in (("position", pos), ("velocity", np.abs(r.dq) / limits.dq_max),
                          ("acceleration", np.abs(r.ddq) / limits.ddq_max), ("jerk", np.abs(jerk) / limits.dddq_max)):
        if ratio.size == 0:
            continue
        for j in range(7):
            k = int(np.argmax(ratio[:, j]))
            if ratio[k, j] > 1.0 + TOLERANCE:
                out.append({"family": family, "joint": j + 1, "t": float(r.t[min(k, r.t.size - 1)]),
                            "ratio": float(ratio[k, j])})
    return out


def _csv(r: Resampled) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t"] + [f"{n}_{j}" for n in ("q", "dq", "ddq") for j in range(1, 8)] + ["gripper", "held"])
    for k in range(r.t.size):
        w.writerow([f"{r.t[k]:.6f}"] + [f"{v:.9g}" for v in np.r_[r.q[k], r.dq[k], r.ddq[k]]]
                   + [int(r.gripper[k]), r.held[k]])
    return buf.getvalue().encode()


def _json(r: Resampled, traj: TimedTrajectory, limits: PandaLimits) -> bytes:
    d = {"format": "tbbf-export", "version": 1, "rate_hz": r.rate_hz, "t": r.t.tolist(), "q": r.q.tolist(),
         "dq": r.dq.tolist(), "ddq": r.ddq.tolist(), "gripper": r.gripper.tolist(), "held": r.held,
         "events": [e.to_dict() for e in traj.events],
         "limits": {"source": str(limits.source) if limits.source else None, "q_min": limits.q_min.tolist(),
                    "q_max": limits.q_max.tolist(), "dq_max": limits.dq_max.tolist(),
                    "ddq_max": limits.ddq_max.tolist(), "dddq_max": limits.dddq_max.tolist()}}
    return json.dumps(d).encode()


def export_trajectory(traj: TimedTrajectory, out: str | Path, *, fmt: str = "csv", rate_hz: float = 1000.0,
                      limits: PandaLimits | None = None, overwrite: bool = False) -> Path:
    """Resample ``traj`` at ``rate_hz``, check it against ``limits`` (default: its hand-off record's, else the
    datasheet's) and write it to ``out`` as ``fmt`` ("csv" or "json"), atomically.

    Raises:
        ExportError: a limit is broken (nothing is written).
        ValidationError: a bad format or rate, or ``out`` exists and ``overwrite`` is not set.
    """
    from tbbf_planner._validate import check_type
    from tbbf_planner.trajectory import TimedTrajectory

    check_type(traj, TimedTrajectory, "traj", "a TimedTrajectory")
    if fmt not in FORMATS:
        raise ValidationError(f"got {fmt!r}", field="--format", expected=" or ".join(FORMATS))
    if limits is None:
        from tbbf_planner.handoff import Handoff
        from tbbf_planner.robot import PandaLimits

        limits = Handoff.of(traj).panda_limits() if "handoff" in traj.meta else PandaLimits.load()
    r = resample(traj, rate_hz)
    bad = check_limits(r, limits)
    if bad:
        worst = max(bad, key=lambda b: b["ratio"])
        raise ExportError(f"{len(bad)} limit(s) broken at {rate_hz:g} Hz, worst {worst['family']} of joint "
                          f"{worst['joint']} at t = {worst['t']:.3f} s ({worst['ratio']:.3f} of its limit)",
                          field="trajectory", expected=f"within the limits of {limits.source or 'the datasheet'}")
    data = _csv(r) if fmt == "csv" else _json(r, traj, limits)
    return atomic_write_bytes(out, data, overwrite=overwrite)
