"""PNG plots of a timed trajectory: joint positions, velocities and accelerations against their limits,
with therblig bands (and their colour key), the gripper events, and manipulability against its threshold."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.plotting import therblig_key
from tbbf_planner.therbligs import THERBLIG_COLORS
from tbbf_planner.trajectory import TimedTrajectory

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_timed_trajectory"]

BAND_ALPHA = 0.25


def _gripper_events(axes: Any, traj: TimedTrajectory) -> None:
    """A dotted vertical line on every axis at each gripper event, labelled ("close cup") on the top one."""
    for e in traj.events:
        for ax in axes:
            ax.axvline(e.at, c="k", lw=0.6, ls=":")
        axes[0].text(e.at, 1.0, f" {e.action} {e.obj}", transform=axes[0].get_xaxis_transform(), rotation=90,
                     ha="right", va="top", fontsize=7, zorder=6,  # above the joint legend
                     bbox=dict(facecolor="white", alpha=0.7, lw=0, pad=0.5))


def _figure(traj: TimedTrajectory, *, limits: Any = None, kin: Any = None,
            manipulability_threshold: float | None = None) -> Figure:
    """The figure :func:`plot_timed_trajectory` writes (the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traj.t
    rows = 4 if kin is not None else 3
    fig, axes = plt.subplots(rows, 1, figsize=(13, 2.6 * rows + 0.6), sharex=True, layout="constrained")
    for ax in axes:
        for s in traj.segments:
            ax.axvspan(t[s.start], t[min(s.stop, t.size - 1)], color=THERBLIG_COLORS[s.therblig],
                       alpha=BAND_ALPHA, lw=0)
    lines = axes[0].plot(t, traj.q, lw=0.9)
    axes[0].set_ylabel("q [rad]")
    if limits is not None:
        axes[1].plot(t, traj.dq / limits.dq_max, lw=0.9)
        axes[2].plot(t, traj.ddq / limits.ddq_max, lw=0.9)
        for ax in axes[1:3]:
            ax.axhline(1.0, ls="--", c="k", lw=0.8)
            ax.axhline(-1.0, ls="--", c="k", lw=0.8)
        axes[1].set_ylabel("dq / dq_max")
        axes[2].set_ylabel("ddq / ddq_max")
    else:
        axes[1].plot(t, traj.dq, lw=0.9)
        axes[2].plot(t, traj.ddq, lw=0.9)
        axes[1].set_ylabel("dq [rad/s]")
        axes[2].set_ylabel("ddq [rad/s²]")
    axes[0].legend(lines, [f"q{i}" for i in range(1, 8)], ncol=7, fontsize=7, loc="upper right")
    if kin is not None:
        stride = max(1, t.size // 600)
        m = np.array([kin.manipulability(q) for q in traj.q[::stride]])
        axes[3].plot(t[::stride], m, c="k", lw=1.0, label="manipulability")
        if manipulability_threshold is not None:
            axes[3].axhline(manipulability_threshold, ls="--", c="r", lw=0.8, label="threshold")
        axes[3].set_ylabel("manipulability")
        axes[3].legend(fontsize=7, loc="upper right")
    _gripper_events(axes, traj)
    therblig_key(fig, {s.therblig for s in traj.segments}, BAND_ALPHA)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"timed trajectory: {traj.duration:.1f} s, {len(traj.segments)} segments", fontsize=10)
    return fig


def plot_timed_trajectory(traj: TimedTrajectory, out: str | Path, *, limits: Any = None, kin: Any = None,
                          manipulability_threshold: float | None = None, dpi: int = 110) -> Path:
    """q, dq/dq_max, ddq/ddq_max over time (limits as dashed lines) with therblig bands and their colour
    key, and each gripper event as a labelled vertical line; the TCP manipulability when ``kin`` is given.

    Args:
        traj: the trajectory to plot.
        out: the PNG path, written atomically.
        limits: joint limits with ``dq_max`` and ``ddq_max`` (rows 2 and 3 are then ratios to them).
        kin: kinematics with ``manipulability(q)``, for a fourth row.
        manipulability_threshold: drawn as a dashed line on the manipulability row.
        dpi: resolution of the PNG.
    """
    import matplotlib.pyplot as plt

    fig = _figure(traj, limits=limits, kin=kin, manipulability_threshold=manipulability_threshold)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())
