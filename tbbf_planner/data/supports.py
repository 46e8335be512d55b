"""Which objects a task lets rest on another: the support relation its script declares.

A task script places one object on another where a Release lowers the held object onto its target (not
back where it was picked, ``at_origin``): the tools into the tool tray, the cup onto the coaster, brick A
onto brick B. Those pairs, and no other, may overlap in a scene of the task
(:meth:`tbbf_planner.scene.Scene.check_layout`).
"""

from __future__ import annotations

from tbbf_planner.data.tasks import TaskSpec, get_task
from tbbf_planner.therbligs import Therblig

__all__ = ["task_supports"]


def task_supports(task: str | TaskSpec) -> frozenset[tuple[str, str]]:
    """The pairs ``(upper, lower)``: ``upper`` is released onto ``lower`` somewhere in ``task``'s script."""
    spec = get_task(task) if isinstance(task, str) else task
    held: str | None = None
    out = set()
    for step in spec.steps:
        if step.therblig is Therblig.GRASP:
            held = step.obj
        elif step.therblig is Therblig.RELEASE:
            if held is not None and step.obj is not None and step.obj != held and not step.params.get("at_origin"):
                out.add((held, step.obj))
            held = None
    return frozenset(out)
