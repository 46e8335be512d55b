"""The transfer's constraint families rebuilt from a problem and a saved joint path.

A :class:`~tbbf_planner.trajectory.JointPath` written by :func:`tbbf_planner.transfer.solve` records, in
``meta["plan"]``, what the solve chose beyond the problem file: the symmetry turn of every object, the
grasps turned about the fingers' axis, the knots that knot refinement added (as demonstration-frame
triplets), the clearance rows it lifted (:attr:`~tbbf_planner.transfer.retarget.Plan.lifts`) and which
families the back-end optimised. :meth:`PlanEvaluator.from_path` rebuilds the plan
and its families from exactly those, so a later stage — the retiming's clearance check, the constraint
report on the timed trajectory — evaluates the same constraints from the saved files alone, with no
object of the solve's process crossing the stage boundary.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.clearance import sample_clearance
from tbbf_planner.transfer.constraints import build_families
from tbbf_planner.transfer.family import Family
from tbbf_planner.transfer.kinematics import SymbolicPanda, symbolic_panda
from tbbf_planner.transfer.report import ConstraintReport, build_report
from tbbf_planner.transfer.retarget import Plan, build_plan

if TYPE_CHECKING:
    from tbbf_planner.trajectory import JointPath
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["PLAN_META_VERSION", "PlanEvaluator", "build_plan_from_meta", "plan_meta"]

#: version of the ``meta["plan"]`` record a joint path carries
PLAN_META_VERSION = 1


def plan_meta(problem: TransferProblem, plan: Plan, expressed: dict[str, bool], backend: str) -> dict[str, Any]:
    """The record of ``plan`` that :meth:`PlanEvaluator.from_path` rebuilds it from (JSON-able)."""
    return {"version": PLAN_META_VERSION, "backend": backend,
            "symmetry_turns": {k: float(plan.symmetry_turn.get(k, 0.0)) for k in problem.X_WO_demo},
            "grasp_rolls": {k: float(v) for k, v in plan.grasp_roll.items()},
            "refine": [[int(plan.frames[k]) for k in tie] for tie in plan.ties],
            "lifts": [[int(f), int(i), str(o), float(v)] for (f, i, o), v in sorted(plan.lifts.items())],
            "expressed": {k: bool(v) for k, v in expressed.items()}}


def build_plan_from_meta(problem: TransferProblem, meta: dict[str, Any]) -> Plan:
    """The plan a :func:`plan_meta` record describes (a record without ``lifts``, written before they were
    recorded, rebuilds a plan without lifts).

    Raises:
        ValidationError: a ``lifts`` entry is not ``[frame, sphere, object, m]``.
    """
    plan = build_plan(problem, dict(meta["symmetry_turns"]), [tuple(t) for t in meta["refine"]],
                      rolls=dict(meta["grasp_rolls"]))
    lifts = {}
    for j, row in enumerate(meta.get("lifts", [])):
        try:
            f, i, o, v = row
            lifts[(int(f), int(i), str(o))] = float(v)
        except (TypeError, ValueError) as e:
            raise ValidationError(f"lifts[{j}] is {row!r}", field=f"meta.plan.lifts[{j}]",
                                  expected="[demonstration frame, sphere index, object name, lift in m]") from e
    return dataclasses.replace(plan, lifts=lifts) if lifts else plan


@dataclass(frozen=True, eq=False)
class PlanEvaluator:
    """The constraint families of one solved plan, evaluated at other knot configurations.

    Attributes:
        problem: the transfer problem.
        plan: the retargeted plan (knots, references, geometry) the path was solved on.
        families: its constraint families (:func:`tbbf_planner.transfer.constraints.build_families`).
        sp: the symbolic model they are evaluated with.
        expressed: per family, whether the back-end optimised it (copied into the report).
        backend: the back-end's name.
    """

    problem: TransferProblem
    plan: Plan
    families: list[Family]
    sp: SymbolicPanda
    expressed: dict[str, bool]
    backend: str

    @classmethod
    def from_path(cls, problem: TransferProblem, path: JointPath) -> PlanEvaluator:
        """Rebuild the plan and families of ``path`` (a transfer's output) for ``problem``.

        Raises:
            ValidationError: ``path`` carries no plan record (not written by ``tbbf solve``), or its knots
                are not those of the plan the record rebuilds (the path belongs to another problem).
        """
        meta = path.meta.get("plan")
        if not isinstance(meta, dict) or meta.get("version") != PLAN_META_VERSION:
            raise ValidationError("the joint path has no plan record", field="meta.plan",
                                  expected=f"a joint path written by tbbf solve (plan record version "
                                           f"{PLAN_META_VERSION})")
        plan = build_plan_from_meta(problem, meta)
        frames = path.meta.get("demo_frames")
        if frames is not None and (len(frames) != plan.n or not np.array_equal(plan.frames, np.asarray(frames))):
            raise ValidationError(f"the plan rebuilt from the problem has {plan.n} knots, the path {len(frames)} "
                                  "(or other demonstration frames)", field="meta.demo_frames",
                                  expected="a joint path solved for this problem")
        sp = symbolic_panda()
        return cls(problem, plan, build_families(problem, plan, sp), sp, dict(meta["expressed"]),
                   str(meta["backend"]))

    def report(self, Q: np.ndarray) -> ConstraintReport:
        """Every family evaluated at ``Q (N, 7)``, one row per knot, summarised per segment."""
        Q = np.asarray(Q, dtype=float)
        if Q.shape != (self.plan.n, 7):
            raise ValidationError(f"Q has shape {Q.shape}", field="Q", expected=f"({self.plan.n}, 7), one row per knot")
        return build_report(self.problem, self.plan, self.families, self.sp, Q, self.expressed, self.backend)

    def clearance_at(self, Q: np.ndarray, knot: np.ndarray) -> np.ndarray:
        """m, the clearance of configurations ``Q (M, 7)`` lying in the knot intervals that start at ``knot
        (M,)``, against the problem's full clearance
        (:func:`tbbf_planner.transfer.clearance.sample_clearance`)."""
        return sample_clearance(self.plan, self.sp, Q, knot, clearance=self.problem.limits.clearance)
