"""Drake simulation check of a timed trajectory, task success criteria, HTML replays and plots.

* :func:`simulate` (``scene, traj -> SimReport``), :func:`default_criteria`, :class:`SimConfig` and its
  parts :class:`ContactConfig`, :class:`ArmControlConfig`, :class:`GraspConfig`, :class:`ForceConfig`,
  :class:`ReplayConfig`.
* :class:`SuccessCriteria`, :class:`TargetPose`, :class:`UseBand` — what a run must achieve;
  :func:`criteria_for_task` writes them down from a task's script.
* :class:`SimReport`, :class:`SimStatus`, :class:`CriterionResult`, :class:`SegmentReport`, :class:`SimLog`.
* :func:`plot_sim` — PNG plots of a report (contact force against its band, tracking error).
* :func:`pick_place_example` — a small scene and hand-made trajectory (tests, benchmarks).

Importing this package imports none of its modules (lazy names, :mod:`tbbf_planner._lazy`); pydrake
loads when :func:`simulate` runs.
"""

from __future__ import annotations

from tbbf_planner._lazy import lazy_exports


_EXPORTS = {
    "simulate": "simulate", "default_criteria": "simulate", "planned_object_poses": "planned",
    "SimConfig": "config", "ContactConfig": "config", "ArmControlConfig": "config", "GraspConfig": "config",
    "ForceConfig": "config", "ReplayConfig": "config",
    "SuccessCriteria": "criteria", "TargetPose": "criteria", "UseBand": "criteria",
    "SimReport": "report", "SimStatus": "report", "SimLog": "report", "CriterionResult": "report",
    "SegmentReport": "report", "ContactEvent": "report",
    "plot_sim": "plots",
    "criteria_for_task": "task_criteria",
    "pick_place_example": "examples",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
