"""Time-parameterisation of a transferred joint path: TOPPRA and Ruckig per therblig segment, verified at
1 kHz (see :mod:`tbbf_planner.timing.retime`).

* :func:`retime` (``path -> TimingResult``), :class:`TimingConfig`, :class:`TimingResult`, :class:`TimingStatus`.
* :func:`plot_timed_trajectory` — a PNG of ``q, dq, ddq`` against the limits.

Importing this package imports none of its modules (lazy names, :mod:`tbbf_planner._lazy`); scipy and
toppra load when :func:`retime` is first used.
"""

from __future__ import annotations

from tbbf_planner._lazy import lazy_exports


_EXPORTS = {
    "retime": "retime",
    "TimingConfig": "config",
    "TimingResult": "config",
    "TimingStatus": "config",
    "plot_timed_trajectory": "plots",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
