"""PNG plots of demonstrations (matplotlib, headless Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from tbbf_planner.demo import DQ, FORCE_E, P_WE, Q, TORQUE_E, Demonstration
from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.therbligs import THERBLIG_COLORS, Therblig, labels_to_segments

__all__ = ["plot_demonstration", "plot_tcp_paths"]


def _bands(ax, t: np.ndarray, labels: np.ndarray | None) -> None:
    if labels is None:
        return
    dt = float(np.median(np.diff(t)))
    for seg in labels_to_segments(labels):
        ax.axvspan(t[seg.start], t[seg.stop - 1] + dt, color=THERBLIG_COLORS[seg.therblig], alpha=0.28, lw=0)


def plot_demonstration(demo: Demonstration, out: str | Path, *, title: str | None = None, dpi: int = 110) -> Path:
    """Joint angles, joint speeds, TCP position, wrist force and torque over time with coloured
    therblig bands, beside the scene image; written atomically as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t = demo.t
    fig = plt.figure(figsize=(15, 10), constrained_layout=True)
    gs = fig.add_gridspec(5, 3)
    axes = [fig.add_subplot(gs[i, 0:2]) for i in range(5)]
    rows = [
        (Q, "joint angle q [rad]", [f"q{i}" for i in range(1, 8)]),
        (DQ, "joint speed dq [rad/s]", [f"dq{i}" for i in range(1, 8)]),
        (P_WE, "TCP position p_WE [m]", ["x", "y", "z"]),
        (FORCE_E, "wrist force (E) [N]", ["fx", "fy", "fz"]),
        (TORQUE_E, "wrist torque (E) [N·m]", ["tx", "ty", "tz"]),
    ]
    for ax, (sl, ylabel, names) in zip(axes, rows):
        _bands(ax, t, demo.labels)
        lines = ax.plot(t, demo.states[:, sl], lw=0.9)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_xlim(t[0], t[-1])
        ax.tick_params(labelsize=7)
        ax.legend(lines, names, fontsize=6, ncol=len(names), loc="upper right", framealpha=0.6)
    axes[-1].set_xlabel("time [s]")
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    ax_img = fig.add_subplot(gs[0:3, 2])
    if demo.image is not None:
        ax_img.imshow(demo.image)
        ax_img.set_title("scene before the task", fontsize=9)
    else:
        ax_img.text(0.5, 0.5, "no scene image", ha="center", va="center")
    ax_img.axis("off")
    ax_leg = fig.add_subplot(gs[3:5, 2])
    ax_leg.axis("off")
    handles = [Patch(color=THERBLIG_COLORS[th], alpha=0.5, label=f"{th.code}  {th.title}") for th in Therblig]
    ax_leg.legend(handles=handles, loc="upper left", fontsize=9, title="therbligs")
    if demo.labels is not None:
        segs = labels_to_segments(demo.labels)
        seq = " ".join(s.therblig.code for s in segs)
        ax_leg.text(0.0, 0.25, f"{len(segs)} segments:\n{seq}", fontsize=8, wrap=True, va="top",
                    transform=ax_leg.transAxes)
    name = title or f"{demo.meta.get('task', 'demonstration')}  ({demo.meta.get('scenario', '')}, seed {demo.meta.get('seed', '-')}, #{demo.meta.get('index', '-')})"
    fig.suptitle(name, fontsize=11)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())


def plot_tcp_paths(scene_demo, image_demo: np.ndarray | None, p_demo: np.ndarray, scene_new, image_new: np.ndarray | None,
                   p_new: np.ndarray, out: str | Path, *, labels_demo: np.ndarray | None = None,
                   labels_new: np.ndarray | None = None, dpi: int = 110) -> Path:
    """The demonstration's TCP path over the demo scene image and the transferred TCP path over the new
    scene image, side by side, each projected through its scene's camera; coloured by therblig when
    per-point labels are given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 5.4), constrained_layout=True)
    for ax, scene, image, p, lab, title in ((axes[0], scene_demo, image_demo, p_demo, labels_demo, "demonstration"),
                                            (axes[1], scene_new, image_new, p_new, labels_new, "transferred")):
        if image is not None:
            ax.imshow(image)
        uv = scene.project(np.asarray(p, dtype=float))
        if lab is None:
            ax.plot(uv[:, 0], uv[:, 1], "-", c="yellow", lw=1.4)
        else:
            colors = [THERBLIG_COLORS[Therblig(int(k))] for k in lab]
            ax.scatter(uv[:, 0], uv[:, 1], c=colors, s=4)
            ax.plot(uv[:, 0], uv[:, 1], "-", c="white", lw=0.5, alpha=0.6)
        # the TCP's shadow on the table shows where it is in the plane
        foot = np.asarray(p, dtype=float).copy()
        foot[:, 2] = 0.0
        uvf = scene.project(foot)
        ax.plot(uvf[:, 0], uvf[:, 1], ":", c="k", lw=0.8, alpha=0.7)
        ax.set_title(f"{title} TCP path (dotted: its ground track)", fontsize=9)
        ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())
