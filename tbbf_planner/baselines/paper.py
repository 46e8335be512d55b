"""The paper's own planner (its Algorithm 2, functions T, F and A): trajectory generalisation by the
registered object transforms, then inverse kinematics; no optimisation.

* **T** — per object, the transform from its demonstrated to its new (registered) pose,
  ``T_O = X_WO_new · X_WO_demo⁻¹``.
* **F** — the demonstration's TCP poses, segment by segment (the therblig segments of the problem).
* **A** — each segment's poses mapped by the transform of the object it acts on,
  ``X_WE_new = T_O · X_WE_demo`` (Grasp / Use / Release: their object; Rest / Delay keep the frame they
  are in), with the frames and transforms of :func:`tbbf_planner.transfer.retarget.build_plan`; a Transport
  blends (smoothstep) the demonstration mapped into the frame it starts in with the demonstration mapped
  into its destination's (:func:`tbbf_planner.baselines.common.frame_poses`). An object whose shape is
  symmetric under a turn about its vertical axis is registered in the equivalent pose nearest the
  demonstrated heading (a PCA axis has no direction; the registration resolves it that way).

Then inverse kinematics follows the mapped poses frame by frame (every demonstration frame, 10 Hz), each
seeded with the previous solution (the first with the demonstration's first configuration); the path
keeps the frames that are the planner's knots. There is no collision avoidance, no limit handling beyond
the joint range, and no grasp search: a pose IK cannot reach within the keyframe
tolerance, or only by jumping to another IK branch, is a failed plan naming its segment.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.baselines.common import (BaselineOutcome, failed_segments, failure_message, follow_by_ik,
                                           frame_poses, knot_path, worst)

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["plan_paper"]


def plan_paper(problem: TransferProblem, kin: PandaKinematics | None = None) -> BaselineOutcome:
    """The paper's trajectory generalisation of ``problem``'s demonstration, followed by IK."""
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.retarget import build_plan

    t0 = time.perf_counter()
    kin = PandaKinematics(limits=problem.panda_limits()) if kin is None else kin
    plan = build_plan(problem)
    dense = frame_poses(problem)  # every demonstration frame, mapped by the same transforms as the knots
    tol = problem.tolerances
    fol = follow_by_ik(kin, dense.X, problem.demo.q[0], position_tol=tol.keyframe_position,
                       rotation_tol=tol.keyframe_rotation)
    rows = plan.frames
    path = knot_path(problem, plan, fol.q[rows], "paper")
    failed = failed_segments(dense.segments, dense.seg, fol, np.arange(dense.seg.size))
    stats = {"method": "paper", "knots": plan.n, "frames_followed": int(dense.seg.size),
             "plan_time_s": time.perf_counter() - t0,
             "symmetry_turns": {k: float(v) for k, v in plan.symmetry_turn.items()}, **worst(fol, rows)}
    if failed:
        return BaselineOutcome("paper", False, path, failure_message("paper", failed), failed, stats)
    return BaselineOutcome("paper", True, path, f"paper: {plan.n} knots followed by IK", [], stats)
