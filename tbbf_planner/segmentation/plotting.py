"""PNG of predicted vs. true therbligs over a demonstration."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from tbbf_planner.therbligs import THERBLIG_COLORS, Therblig

__all__ = ["plot_segmentation"]


def plot_segmentation(demo, result, path: str | Path) -> Path:
    """Bands of the predicted (and, when the demonstration is labelled, true) therbligs over time, and the
    per-frame probabilities."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from tbbf_planner.io import atomic_write_bytes
    from tbbf_planner.therbligs import labels_to_segments

    rows = [("predicted", result.labels)]
    if demo.labels is not None:
        rows.insert(0, ("true", demo.labels))
    t = demo.t
    dt = demo.dt
    fig, axes = plt.subplots(2, 1, figsize=(11, 3.6), sharex=True, gridspec_kw={"height_ratios": [1, 1.6]})
    ax = axes[0]
    for r, (name, lab) in enumerate(rows):
        for s in labels_to_segments(lab):
            ax.barh(r, s.length * dt, left=t[s.start], color=THERBLIG_COLORS[s.therblig], edgecolor="none")
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    ax.invert_yaxis()
    title = f"{demo.task or 'demonstration'}: {result.model}"
    if demo.labels is not None:
        title += f", frame accuracy {100 * float(np.mean(result.labels == demo.labels)):.1f} %"
    ax.set_title(title, fontsize=10)
    ax.legend(handles=[Patch(color=THERBLIG_COLORS[th], label=th.code) for th in Therblig], ncol=7,
              fontsize=7, loc="upper right", bbox_to_anchor=(1.0, 1.45), frameon=False)
    ax2 = axes[1]
    for th in Therblig:
        ax2.plot(t, result.probabilities[:, int(th)], color=THERBLIG_COLORS[th], lw=1)
    ax2.set_ylabel("probability")
    ax2.set_xlabel("t [s]")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
