"""An object of several parts is kept clear of part by part (transfer/retarget.object_prisms), not as one
prism of its whole footprint as tall as its tallest part.

Paper stamping com 1412 (a fresh end-to-end trial, captured with ``conftest.captured_problem``): a pen
holder (a 3-cm tray, pens up to 17 cm) stands beside the stamp. As one prism (14 x 8 x 17 cm) it left the
hand 22 mm short of its clearance at the stamp's grasp whichever way the stamp was taken; the roll search
then turned the grasp into a posture whose forearm ran into the water bottle at the paper, and the solve
ended at the iteration limit (30 ws). Perceived as its tray and its two pens (perception/obstacles:
``merge_overlapping`` keeps the parts), the demonstrated grasp is clear and the problem solves.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.scene import ObjectSpec, Part, SceneObject
from tbbf_planner.transfer import solve
from tbbf_planner.transfer.grasp_checks import HAND_BLOCK_TOL
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.retarget import _object_box, build_plan, object_prisms
from tbbf_planner.transfer.warm_start import warm_start_score

CASE = Path(__file__).parent / "parts_stamping_com_1412.json"
PEN_HOLDER = "obstacle_3"


def test_a_composite_is_one_prism_per_part_and_they_hold_it():
    spec = ObjectSpec("holder", "composite", (), 0.4, parts=(
        Part("box", (0.14, 0.08, 0.03)), Part("cylinder", (0.025, 0.11), xyz=(-0.035, 0.0, 0.03)),
        Part("cylinder", (0.018, 0.14), xyz=(0.04, 0.01, 0.03))))
    X = SceneObject(spec, 0.5, -0.2, 0.4).X_WO
    prisms = object_prisms(spec, X)
    assert [round(p.height, 4) for p in prisms] == [0.03, 0.14, 0.17]
    # every bounding point of the object lies in one of them
    pts = spec.hull_points_O() @ X[:3, :3].T + X[:3, 3]
    inside = np.min([p.signed_distance(pts) for p in prisms], axis=0)
    assert inside.max() <= 1e-9
    # 3 cm over the tray, beside the pens: free; the one prism of the whole object says it is inside
    free = (X @ np.array([0.0, -0.03, 0.06, 1.0]))[:3]
    assert min(float(p.signed_distance(free[None])[0]) for p in prisms) > 0.01
    assert float(_object_box(spec, X).signed_distance(free[None])[0]) < 0.0
    # a box or a cylinder stays one prism
    can = ObjectSpec("can", "cylinder", (0.03, 0.1), 0.2)
    assert len(object_prisms(can, np.eye(4))) == 1


@pytest.fixture(scope="module")
def case(captured_problem):
    return captured_problem(CASE)


def _as_one_prism(prob):
    """``prob`` with the pen holder as the one box around its parts (what perception gave before)."""
    so = prob.scene.object(PEN_HOLDER)
    b = _object_box(so.spec, so.X_WO)
    spec = ObjectSpec(PEN_HOLDER, "box", (2 * b.half[0], 2 * b.half[1], b.height), so.spec.mass, category="obstacle")
    X = np.eye(4)
    X[:2, :2] = [[np.cos(b.yaw), -np.sin(b.yaw)], [np.sin(b.yaw), np.cos(b.yaw)]]
    X[:2, 3] = b.xy
    objs = tuple(dataclasses.replace(o, spec=spec, x=float(b.xy[0]), y=float(b.xy[1]), yaw=float(b.yaw))
                 if o.spec.name == PEN_HOLDER else o for o in prob.scene.objects)
    return dataclasses.replace(prob, scene=dataclasses.replace(prob.scene, objects=objs),
                               X_WO_new={**prob.X_WO_new, PEN_HOLDER: X})


def _hand_shortfall(prob):
    sp = symbolic_panda()
    plan = build_plan(prob, {"stamp": np.pi / 4, "ink_pad": np.pi})
    _, _, ok, blocked = warm_start_score(plan, sp.kin, prob.panda_limits(), prob.limits.joint_margin, prob, sp)
    return blocked, ok


def test_the_pen_holder_is_its_tray_and_its_pens(case):
    so = case.scene.object(PEN_HOLDER)
    assert so.spec.shape == "composite" and len(so.spec.parts) == 3
    heights = sorted(p.height for p in object_prisms(so.spec, np.asarray(case.X_WO_new[PEN_HOLDER])))
    assert heights[0] < 0.04 and heights[-1] > 0.16


def test_the_stamp_grasp_is_clear_of_the_parts_not_of_the_one_prism(case):
    blocked, ok = _hand_shortfall(case)
    assert blocked <= HAND_BLOCK_TOL and ok.all()
    blocked_box, _ = _hand_shortfall(_as_one_prism(case))
    assert blocked_box > 0.015, blocked_box


def test_the_trial_solves(case):
    res = solve(case, time_limit=30)
    assert res.ok, res.message
    assert res.stats["work_used_ws"] < 10.0
