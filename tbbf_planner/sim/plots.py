"""PNG plots of a simulation check (matplotlib, headless Agg backend, atomic writes)."""

from __future__ import annotations

import io
from pathlib import Path
from collections.abc import Sequence
from typing import TYPE_CHECKING

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import atomic_write_bytes
from tbbf_planner.plotting import therblig_key
from tbbf_planner.therbligs import THERBLIG_COLORS, Therblig

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tbbf_planner.sim.criteria import SuccessCriteria
    from tbbf_planner.sim.report import SimReport

__all__ = ["plot_sim"]

BAND_ALPHA = 0.2


def _figure(report: SimReport, *, criteria: SuccessCriteria | None = None,
            segments: Sequence[tuple[str, float, float]] | None = None) -> Figure:
    """The figure :func:`plot_sim` writes (the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = report.log
    if log is None:
        raise ValidationError("the report has no log (the simulation did not run)", field="report.log",
                              expected="a report from a completed simulation")
    segs = segments if segments is not None else [(s.therblig, s.t_start, s.t_stop) for s in report.segments]
    segs = [(Therblig.from_code(code), a, b) for code, a, b in segs]
    fig, axes = plt.subplots(3, 1, figsize=(12, 8.6), sharex=True, layout="constrained")
    for ax in axes:
        for th, a, b in segs:
            ax.axvspan(a, b, color=THERBLIG_COLORS[th], alpha=BAND_ALPHA, lw=0)

    ax = axes[0]
    ax.plot(log.t, log.env_force, color="k", lw=1, label="contact force |f| (hand + held object)")
    for b in (criteria.use_bands if criteria is not None else ()):
        ax.fill_between([b.t_start, b.t_stop], b.force_lo, b.force_hi, color="tab:green", alpha=0.3,
                        label=f"Use band [{b.force_lo:g}, {b.force_hi:g}] N")
    ax.set_ylabel("force [N]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"simulation check: {report.status.value}")

    ax = axes[1]
    ax.plot(log.t, log.tracking_error, color="tab:blue", lw=1, label="max_j |q_j - q_des_j|")
    if criteria is not None:
        ax.axhline(criteria.max_tracking_error, color="tab:red", ls="--", label="limit")
    ax.set_ylabel("tracking error [rad]")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[2]
    ax.plot(log.t, log.torque_ratio, color="tab:purple", lw=1, label="max_j |tau_j| / tau_max_j")
    ax.axhline(criteria.torque_ratio_max if criteria is not None else 1.0, color="tab:red", ls="--", label="limit")
    ax.set_ylabel("torque ratio")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", fontsize=8)
    therblig_key(fig, {th for th, _, _ in segs}, BAND_ALPHA)
    return fig


def plot_sim(report: SimReport, out: str | Path, *, criteria: SuccessCriteria | None = None,
             segments: Sequence[tuple[str, float, float]] | None = None, dpi: int = 110) -> Path:
    """Contact force against its band during each Use interval, tracking error against its limit and
    the torque ratio over time, with the therblig segments shaded and their colour key; written
    atomically as a PNG.

    Args:
        report: a :class:`~tbbf_planner.sim.report.SimReport` with its ``log``.
        out: the PNG path.
        criteria: the :class:`~tbbf_planner.sim.criteria.SuccessCriteria` checked (for bands and limits).
        segments: optional ``(therblig code, t_start, t_stop)`` triples to shade (default: the report's).
        dpi: resolution of the PNG.
    """
    import matplotlib.pyplot as plt

    fig = _figure(report, criteria=criteria, segments=segments)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(out, buf.getvalue())
