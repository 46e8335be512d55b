"""Success criteria of a task from its script (:class:`tbbf_planner.data.tasks.TaskSpec`).

:func:`criteria_for_task` writes down what a run of ``task`` in ``scene`` along ``traj`` must achieve:

* every grasped object ends where the plan releases it (:func:`~tbbf_planner.sim.simulate.default_criteria`);
* no object outside the task's own objects (distractors, clutter) is touched;
* each Use segment of the trajectory, matched in order to the script's Use steps, gets a force band from
  the step's nominal normal force ``F`` (``params['force']``, N):

  - ``strokes`` / ``circles`` (sustained contact): ``[F (1 - rel_tol), F (1 + rel_tol)]`` over the
    interval in which the trajectory plans the contact (its planned contact force, ``wrench_W``, at or
    above ``F / 2``: a Use segment also holds the tool's descent and lift-off, which take a third of
    it or more in a demonstration) without its first and last ``edge_fraction``; if the plan has no
    such contact over at least ``min_contact_share`` of the segment, over the whole segment without
    its first and last ``edge_fraction`` (a plan that does not press fails there);
  - ``press`` (short presses within the segment): the segment's PEAK force must lie in
    ``[F (1 - rel_tol), F (1 + rel_tol)]`` — the press must reach the force, and not exceed it (a press
    that never touches fails);
  - ``tilt`` / ``flip`` (no intended contact): ``[0, no_contact_max]``.
"""

from __future__ import annotations

import logging

from tbbf_planner.sim.criteria import SuccessCriteria, UseBand

__all__ = ["criteria_for_task"]

log = logging.getLogger(__name__)


def criteria_for_task(task, scene, traj, *, rel_tol: float = 0.5, edge_fraction: float = 0.15,
                      no_contact_max: float = 5.0, min_fraction: float = 0.9, min_contact_share: float = 0.3,
                      **kw) -> SuccessCriteria:
    """The criteria of the module docstring.

    Args:
        task: a :class:`~tbbf_planner.data.tasks.TaskSpec` or a task name.
        scene: the new :class:`~tbbf_planner.scene.Scene`; traj: the :class:`TimedTrajectory` to check.
        rel_tol: relative half-width of a sustained-contact band; edge_fraction: share of the
            contact interval (or of the Use segment) left out at each end for sustained-contact bands;
            no_contact_max: N, the band's top for Use steps without intended contact; min_fraction: of
            each band; min_contact_share: the shortest planned contact, as a share of its segment, that
            sets a band's interval.
        kw: passed on to :class:`SuccessCriteria` (``max_tracking_error``, ...).
    """
    from tbbf_planner.data.tasks import get_task
    from tbbf_planner.sim.simulate import _seg_times, default_criteria
    from tbbf_planner.therbligs import Therblig

    spec = get_task(task) if isinstance(task, str) else task
    base = default_criteria(scene, traj)
    own = set(spec.object_names)
    untouchable = tuple(n for n in scene.object_names if n not in own and n in base.untouchable)
    steps = [s for s in spec.steps if s.therblig is Therblig.USE]
    segs = [st for st in _seg_times(traj) if st[1] == Therblig.USE.code]
    bands = []
    if len(steps) != len(segs):
        log.warning("task %s has %d Use steps but the trajectory %d Use segments: no force bands",
                    spec.name, len(steps), len(segs))
    else:
        for step, (i, _code, obj, a, b) in zip(steps, segs):
            force = float(step.params.get("force", 0.0))
            if step.motion in ("strokes", "circles") and force > 0:
                lo, hi = _planned_contact(traj, a, b, 0.5 * force)
                if hi - lo < min_contact_share * (b - a):
                    lo, hi = a, b
                edge = edge_fraction * (hi - lo)
                bands.append(UseBand(lo + edge, hi - edge, force * (1 - rel_tol), force * (1 + rel_tol),
                                     min_fraction, obj, i))
            elif step.motion == "press" and force > 0:
                bands.append(UseBand(a, b, force * (1 - rel_tol), force * (1 + rel_tol), min_fraction, obj, i,
                                     peak=True))
            else:
                bands.append(UseBand(a, b, 0.0, no_contact_max, min_fraction, obj, i))
    meta = {"task": spec.name, "rel_tol": rel_tol, "edge_fraction": edge_fraction}
    return SuccessCriteria(targets=base.targets, use_bands=tuple(bands), untouchable=untouchable,
                           meta=meta, **kw)


def _planned_contact(traj, a: float, b: float, f_min: float) -> tuple[float, float]:
    """First and last time in ``[a, b)`` at which the planned contact force ``|wrench_W[:3]|`` is at least
    ``f_min`` N; ``(a, a)`` if never (or the trajectory plans no wrench)."""
    import numpy as np

    W = getattr(traj, "wrench_W", None)
    if W is None:
        return a, a
    t = np.asarray(traj.t)
    m = (t >= a) & (t < b) & (np.linalg.norm(np.asarray(W)[:, :3], axis=1) >= f_min)
    if not m.any():
        return a, a
    return float(t[m][0]), float(t[m][-1])
