"""The turn of a shared target chosen by whether every object handled on it can still be handled
(:func:`target_turns`).

A Use / Release target that is not itself grasped (the foam blocks' flip pad) has discrete symmetry
turns like any box, and its turn moves every keyframe of every object flipped or placed on it. Objects
handled on it can disagree: block a's flip can be followed by the arm only with the pad one way round,
block b's only with it the other way (the demonstration puts b where a was, turned by a half turn, so no
per-block turn helps). The per-keyframe checks pass such layouts (each keyframe is reachable on its own);
what fails is following a flip's path continuously, inside the joint margins and at the demonstration's
joint speeds. The grasp search after this one turns only the grasped objects, so a pad turned the wrong way
round is never undone. This screen tracks, per turn of the target and per grasped object handled on it,
the object's grasps (symmetry turns x rolls, the demonstrated one first) until one lets inverse kinematics
follow every contact run of that object — its Grasp and its runs on the target —
(:func:`~tbbf_planner.transfer.warm_start.track_segment`), and keeps the target turns under which every
object has such a grasp. IK tracking is local (seeded restarts), so a turn under which some object has
none is evidence, not proof: no turn is ever declared infeasible here; a layout under which no turn serves
every object is reported (``conflict``) and left to the solver.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.grasp_search import GRASP_ROLLS, _holder_at, same_turn
from tbbf_planner.transfer.retarget import CONTACT, build_plan
from tbbf_planner.transfer.symmetry import symmetric_turns, yaw_symmetry
from tbbf_planner.transfer.warm_start import contact_chains, track_segment

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["SCREEN_ROLLS", "TargetScreen", "target_turns"]

log = logging.getLogger(__name__)

#: rad, the grasp rolls (about the fingers' closing axis) the screen tries per grasp turn, the
#: demonstrated grasp first: those of the grasp search (``grasp_search.GRASP_ROLLS``) with 0
SCREEN_ROLLS = (0.0, *GRASP_ROLLS)


@dataclass
class TargetScreen:
    """What :func:`target_turns` found for one target.

    Attributes:
        target: the object the others are handled on.
        turns: rad, its symmetry turns, each mapped to the grasped objects handled on it and, per object,
            the first grasp ``(turn, roll)`` under which all its contact runs track (None: none found).
        kept: the turns under which every object has one.
        complete: whether the budget let every turn be screened.
    """

    target: str
    turns: dict[float, dict[str, tuple[float, float] | None]] = field(default_factory=dict)
    kept: list[float] = field(default_factory=list)
    complete: bool = True

    @property
    def conflict(self) -> bool:
        """No turn of the target serves every object handled on it (evidence only: IK is local)."""
        return self.complete and not self.kept

    def to_dict(self) -> dict:
        return {"target": self.target, "kept_turns_rad": self.kept, "conflict": self.conflict,
                "complete": self.complete,
                "turns": [{"turn_rad": t, "grasps": {k: (None if v is None else {"turn_rad": v[0], "roll_rad": v[1]})
                                                     for k, v in per.items()}} for t, per in self.turns.items()]}


def _spec(problem: TransferProblem, name: str):
    return next((o.spec for o in problem.scene.objects if o.name == name), None)


def _turns(problem: TransferProblem, name: str) -> list[float]:
    """The discrete symmetry turns of ``name`` (rad, absolute as :func:`build_plan` takes them, the
    nearest-heading one first); a single one for a continuous or no symmetry."""
    spec = _spec(problem, name)
    sigma = yaw_symmetry(spec) if spec is not None else 2 * math.pi
    if not 0.0 < sigma < 2 * math.pi - 1e-9:
        return []
    return symmetric_turns(spec, problem.X_WO_new[name], problem.X_WO_demo[name])


def _handled_on(problem: TransferProblem, plan, target: str) -> list[str]:
    """The grasped objects whose grasps place the hand at the contact runs on ``target``, in order."""
    out: list[str] = []
    for s in plan.knot_segments:
        if s.obj == target and s.therblig in CONTACT and s.stop > s.start:
            held = _holder_at(problem, plan, s.start)
            if held is not None and held != target and held not in out:
                out.append(held)
    return out


def _tracks(problem: TransferProblem, kin: PandaKinematics, turns: dict, rolls: dict, obj: str, target: str,
            budget: Budget | None) -> bool | None:
    """Whether IK follows every contact run of ``obj`` (those acting on it, and those on ``target`` it is
    held at) under the grasps ``turns`` / ``rolls``; None where the budget ran out."""
    plan = build_plan(problem, turns, rolls=rolls or None)
    dq_max = np.asarray(problem.panda_limits().dq_max) * problem.limits.velocity_scale
    runs = [c for c in contact_chains(plan) if c.stop > c.start and (
        any(s.obj == obj for s in plan.knot_segments if c.start <= s.start < c.stop)
        or (c.obj == target and _holder_at(problem, plan, c.start) == obj))]
    for c in runs:
        if budget is not None and budget.spent():
            return None
        if not track_segment(plan, kin, c, margin=problem.limits.joint_margin, dq_max=dq_max):
            return False
    return True


def target_turns(problem: TransferProblem, kin: PandaKinematics, budget: Budget | None = None
                 ) -> list[TargetScreen]:
    """Per Use / Release target that is not grasped, has discrete symmetry turns and has two or more
    grasped objects handled on it, the :class:`TargetScreen` (module docstring). Objects' grasps are tried
    in the order: their own symmetry turns (nearest heading first), at each the rolls of
    :data:`SCREEN_ROLLS`; an object's search stops at the first grasp that tracks."""
    grasped = {s.obj for s in problem.segments if s.therblig is Therblig.GRASP}
    base = build_plan(problem)
    targets = []
    for s in problem.segments:
        if (s.therblig in (Therblig.USE, Therblig.RELEASE) and s.obj in problem.X_WO_new and s.obj not in grasped
                and s.obj not in targets):
            targets.append(s.obj)
    out = []
    for target in targets:
        t_turns = _turns(problem, target)
        objs = _handled_on(problem, base, target)
        if len(t_turns) < 2 or len(objs) < 2:
            continue
        screen = TargetScreen(target)
        for tt in t_turns:
            per: dict[str, tuple[float, float] | None] = {}
            for obj in objs:
                hit = None
                for bt in (_turns(problem, obj) or [float(base.symmetry_turn.get(obj, 0.0))]):
                    for r in SCREEN_ROLLS:
                        ok = _tracks(problem, kin, {target: tt, obj: bt}, {obj: r} if r else {}, obj, target, budget)
                        if ok is None:
                            screen.complete = False
                            break
                        if ok:
                            hit = (float(bt), float(r))
                            break
                    if hit is not None or not screen.complete:
                        break
                per[obj] = hit
                if hit is None:
                    break  # this turn serves not every object: the others need not be screened
            screen.turns[float(tt)] = per
            if screen.complete and len(per) == len(objs) and all(v is not None for v in per.values()):
                screen.kept.append(float(tt))
            if not screen.complete:
                break
        log.info("target %s: turns serving every object handled on it %s%s", target,
                 [round(t, 3) for t in screen.kept], "" if screen.complete else " (budget spent: incomplete)")
        out.append(screen)
    return out


def restricted_turns(screens: list[TargetScreen]) -> dict[str, list[float]]:
    """The targets whose turns the screens narrow (some kept, not all): target -> the kept turns."""
    out = {}
    for s in screens:
        if s.complete and s.kept and len(s.kept) < len(s.turns):
            out[s.target] = list(s.kept)
    return out


def allowed_turn(restrict: dict[str, list[float]], name: str, a: float) -> bool:
    """Whether turn ``a`` of ``name`` is among those ``restrict`` keeps (any, where it keeps none)."""
    keep = restrict.get(name)
    return not keep or any(same_turn(a, b) for b in keep)
