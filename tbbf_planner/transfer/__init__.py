"""Trajectory transfer: therblig segments become constraints of a trajectory optimisation that retargets
one demonstration to new object poses (CasADi + IPOPT or Drake back-end), with a per-therblig
constraint report.

Public API (lazy imports; pydrake and casadi load only when used):

* :class:`TransferProblem`, :func:`load_problem`, :func:`make_problem`, :func:`save_problem` — problem files.
* :func:`solve` → :class:`TransferResult` (:class:`TransferStatus`, JointPath, ConstraintReport, stats).
* :class:`ConstraintReport`, :func:`print_report`.
"""

from __future__ import annotations

from tbbf_planner._lazy import lazy_exports


_EXPORTS = {
    "TransferProblem": "problem", "load_problem": "problem", "make_problem": "problem", "save_problem": "problem",
    "Limits": "problem", "Tolerances": "problem", "KnotConfig": "problem", "BackendConfig": "problem",
    "solve": "solve", "TransferResult": "solve", "TransferStatus": "solve",
    "ConstraintReport": "report", "print_report": "report", "build_plan": "retarget",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
