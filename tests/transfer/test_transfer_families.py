"""What the transfer knows about a constraint family is an attribute of its class; the tables keyed by
family name (units, formulations, active-set pruning, diagnosis groups, timing-dependent families) are
derived from those, and a solver's row masks are passed to it, not set on the families."""

import numpy as np
import pytest

from tbbf_planner.transfer.active_set import PRUNE, PRUNE_DRAKE, initial_masks
from tbbf_planner.transfer.backends import BackendOutcome, family_rows
from tbbf_planner.transfer.constraints import (FAMILY_CLASSES, FAMILY_UNITS, FORMULATION, TIMING_FAMILIES,
                                               build_families)
from tbbf_planner.transfer.diagnose import GROUPS
from tbbf_planner.transfer.family import NumericCache, evaluate_numeric
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.problem import _generated, make_problem
from tbbf_planner.transfer.retarget import build_plan


@pytest.fixture(scope="module")
def setup():
    d = _generated("paper_stamping", "com", 0, 0, 30.0)
    o = d.scene_obj().object("stamp")
    prob = make_problem(d, {"stamp": [o.x - 0.04, o.y + 0.03, o.yaw + 0.2]})
    sp = symbolic_panda()
    plan = build_plan(prob)
    return prob, plan, sp, build_families(prob, plan, sp)


def test_every_family_has_a_class_with_its_attributes(setup):
    _, _, _, fams = setup
    names = [f.name for f in fams]
    assert len(set(names)) == len(names) == len(FAMILY_CLASSES)
    assert set(names) == set(FAMILY_UNITS) == {c.name for c in FAMILY_CLASSES}
    for f in fams:
        assert FAMILY_UNITS[f.name] == f.unit and f.diagnosis_group
        assert set(f.formulation) == {"casadi", "drake"}
    for be in ("casadi", "drake"):
        assert set(FORMULATION[be]) == set(names)
    assert TIMING_FAMILIES == ("joint_velocity", "joint_acceleration")


def test_the_diagnosis_groups_and_the_pruning_keep_their_order_and_values():
    """The diagnosis relaxes the groups in this order (the order of its blocking / conflicting lists)."""
    assert list(GROUPS.items()) == [
        ("pose", ("keyframe_position", "keyframe_orientation", "path_position", "path_orientation")),
        ("joint_timing", ("joint_velocity", "joint_acceleration")), ("hold_still", ("hold_still",)),
        ("refined_knot", ("refined_knot",)), ("singularity", ("singularity",)), ("torque", ("torque",)),
        ("table_clearance", ("table_clearance",)), ("object_clearance", ("object_clearance",)),
        ("self_clearance", ("self_clearance",)), ("joint_position", ("joint_position",)), ("retreat", ("retreat",))]
    assert PRUNE == {"torque": ("rel", 0.6), "table_clearance": ("abs", 0.10), "singularity": ("abs", 0.02),
                     "object_clearance": ("distance", 0.06), "self_clearance": ("distance", 0.06)}
    assert PRUNE_DRAKE == dict(PRUNE, joint_velocity=("rel", 0.5), joint_acceleration=("rel", 0.5))
    assert {o.value for o in BackendOutcome} == {"solved", "infeasible", "iteration_limit", "numerical_failure"}


def test_row_masks_are_passed_to_the_solver_not_set_on_the_families(setup):
    """The object-clearance pairs far from every object at the warm start are left out of the solver's
    rows through its mask; the families themselves are unchanged (every row evaluated numerically)."""
    import casadi as ca

    _, plan, sp, fams = setup
    Q0 = plan.q_demo
    full = {f.name: evaluate_numeric(f, Q0, sp)[0].size for f in fams}
    masks = initial_masks(fams, Q0, sp, cache=NumericCache())
    oc = masks["object_clearance"]
    assert oc.size == full["object_clearance"] and 0 < oc.sum() < oc.size
    X = ca.MX.sym("q", 7, plan.n)
    _, _, gs, lbg, _, expressed, _ = family_rows(fams, X, sp, masks)
    assert all(expressed.values())
    n_rows = sum(int(g.shape[0]) for g in gs)
    assert n_rows < sum(n for k, n in full.items() if k != "joint_position")
    assert {f.name: evaluate_numeric(f, Q0, sp)[0].size for f in fams} == full
    assert not any(hasattr(f, "active") for f in fams)
    np.testing.assert_array_equal(masks["object_clearance"], oc)
