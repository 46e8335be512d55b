"""PNG plots of demonstrations and of a transfer's TCP paths (matplotlib, headless Agg backend)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.demo import DQ, FORCE_E, P_WE, Q, TORQUE_E, Demonstration
from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.therbligs import THERBLIG_COLORS, Therblig, labels_to_segments

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tbbf_planner.scene import Scene, SceneObject

__all__ = ["moved_objects", "plot_demonstration", "plot_tcp_paths"]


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


#: position (m) or yaw (rad) change above which an object counts as moved between two scenes.
MOVED_TOL = 1e-6


def moved_objects(scene_demo: Scene, scene_new: Scene, tol: float = MOVED_TOL) -> list[tuple[SceneObject, SceneObject]]:
    """``(object in the demo scene, same object in the new scene)`` for each object, by name, whose pose
    (x, y, yaw) differs between the two scenes by more than ``tol``."""
    new_by_name = {o.name: o for o in scene_new.objects}
    moved = []
    for o in scene_demo.objects:
        n = new_by_name.get(o.name)
        if n is None:
            continue
        dyaw = (n.yaw - o.yaw + np.pi) % (2 * np.pi) - np.pi
        if max(abs(n.x - o.x), abs(n.y - o.y), abs(dyaw)) > tol:
            moved.append((o, n))
    return moved


def _outline(ax, scene: Scene, obj: SceneObject, **style) -> None:
    """The object's footprint on the table plane, projected through ``scene``'s camera."""
    for fp in obj.footprints():
        if fp.vertices is not None:
            xy = np.vstack([fp.vertices, fp.vertices[:1]])
        else:
            a = np.linspace(0.0, 2 * np.pi, 33)
            xy = fp.center + fp.radius * np.stack([np.cos(a), np.sin(a)], axis=1)
        uv = scene.project(np.column_stack([xy, np.zeros(len(xy))]))
        ax.plot(uv[:, 0], uv[:, 1], **style)


def _mark_moved(ax, scene: Scene, moved: list[tuple[SceneObject, SceneObject]]) -> None:
    """On the new scene's image: each moved object's old outline (dashed), new outline (solid), an arrow
    from its old to its new position and its name."""
    for old, new in moved:
        _outline(ax, scene, old, c="white", lw=1.0, ls="--", alpha=0.9)
        _outline(ax, scene, new, c="cyan", lw=1.4)
        uv_old, uv_new = scene.project(np.array([[old.x, old.y, 0.0], [new.x, new.y, 0.0]]))
        if np.isfinite(uv_old).all() and np.isfinite(uv_new).all():
            ax.annotate("", xy=tuple(uv_new), xytext=tuple(uv_old),
                        arrowprops=dict(arrowstyle="->", color="cyan", lw=1.4))
        if np.isfinite(uv_new).all():
            ax.text(uv_new[0], uv_new[1], f" {new.name} (moved)", color="cyan", fontsize=8, ha="left", va="bottom",
                    bbox=dict(facecolor="black", alpha=0.5, lw=0, pad=1))


def _tcp_figure(scene_demo: Scene, image_demo: np.ndarray | None, p_demo: np.ndarray, scene_new: Scene,
                image_new: np.ndarray | None, p_new: np.ndarray, *, labels_demo: np.ndarray | None = None,
                labels_new: np.ndarray | None = None) -> Figure:
    """The figure :func:`plot_tcp_paths` writes (the caller closes it)."""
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
    moved = moved_objects(scene_demo, scene_new)
    if moved:
        _mark_moved(axes[1], scene_new, moved)
        axes[1].set_title(f"transferred TCP path (dotted: its ground track; cyan: moved "
                          f"{', '.join(n.name for _, n in moved)}, dashed: where it was)", fontsize=9)
    return fig


def plot_tcp_paths(scene_demo: Scene, image_demo: np.ndarray | None, p_demo: np.ndarray, scene_new: Scene,
                   image_new: np.ndarray | None, p_new: np.ndarray, out: str | Path, *,
                   labels_demo: np.ndarray | None = None, labels_new: np.ndarray | None = None,
                   dpi: int = 110) -> Path:
    """The demonstration's TCP path over the demo scene image and the transferred TCP path over the new
    scene image, side by side, each projected through its scene's camera; coloured by therblig when
    per-point labels are given. On the new scene's image each object that moved between the two scenes
    is outlined where it is (solid) and where it was (dashed), with an arrow between and its name."""
    import matplotlib.pyplot as plt

    fig = _tcp_figure(scene_demo, image_demo, p_demo, scene_new, image_new, p_new, labels_demo=labels_demo,
                      labels_new=labels_new)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())


def therblig_key(fig, therbligs, band_alpha: float) -> None:
    """A figure legend with the code and name of each therblig in ``therbligs``, in the colour of its band
    (drawn at ``band_alpha``) — the key of every plot with therblig bands."""
    from matplotlib.patches import Patch

    handles = [Patch(color=THERBLIG_COLORS[th], alpha=min(1.0, 2 * band_alpha), label=f"{th.code}  {th.title}")
               for th in sorted(therbligs)]
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8,
                   title="therbligs", title_fontsize=8)
