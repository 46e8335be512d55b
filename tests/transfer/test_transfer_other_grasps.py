"""A grasp the layout blocks is not the end of a transfer: the other grasps the object allows (its symmetry
turns, each turned about the fingers' axis) are tried before the retries give up, and a layout that blocks
every one of them is still diagnosed blocked, with the obstacle and the shortfall."""

import importlib

import numpy as np
import pytest

from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.grasp_search import (GRASP_ROLLS, HAND_BLOCK_TOL, blocked_objects, free_grasps,
                                                turn_check)
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.warm_start import warm_start_score

solve_mod = importlib.import_module("tbbf_planner.transfer.solve")  # the package exports the function `solve`


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


@pytest.fixture(scope="module")
def fresh_foam_com():
    """foam block flipping com, a fresh demonstration and unfiltered layout (seed 104): taking foam_block_b
    with its grasp turned 0.6 rad about the fingers' axis puts the hand 83 mm short of its clearance from
    the tissue box one way round and out of reach the other (the grasp search once chose that turn, and
    the retries stopped there); the grasp as demonstrated, from the block's other side, is clear."""
    from tbbf_planner.transfer.fresh_bench import fresh_problem

    return fresh_problem("foam_block_flipping", "com", 104)


def test_a_blocked_grasp_is_freed_by_another_grasp_and_the_transfer_solves(fresh_foam_com, sp):
    p = fresh_foam_com
    plan = build_plan(p, rolls={"foam_block_b": 0.6})
    blocked = blocked_objects(p, sp.kin, sp, None, plan.grasp_roll)
    assert [(b["object"], b["against"]) for b in blocked] == [("foam_block_b", "tissue_box")]
    assert blocked[0]["hand_margin_m"] < -0.05
    alt, still = free_grasps(p, sp.kin, sp, plan, blocked)
    assert still == [] and alt is not None
    freed = alt[0]
    turn = freed.symmetry_turn.get("foam_block_b", 0.0)
    assert turn_check(p, sp.kin, "foam_block_b", turn, sp, freed.grasp_roll).hand_margin >= -HAND_BLOCK_TOL
    assert alt[1].shape == (freed.n, 7) and alt[2].shape == (freed.n,)
    # the retries from the blocked grasp: the freed grasp is solved next, and solves
    _, Q0, ok, _ = warm_start_score(plan, sp.kin, p.panda_limits(), p.limits.joint_margin, p, sp)
    whole = Budget.begin(60.0)
    su = solve_mod._Setup(p, sp, "casadi", dict(p.backend.options), whole.until(solve_mod.ATTEMPT_SHARE), whole)
    att, attempts, left_blocked, _ = solve_mod._attempts(su, plan, Q0, ok, retries=2)
    assert att.satisfied, att.result.raw_status
    assert attempts == 2 and left_blocked == []
    assert "foam_block_b" not in att.plan.grasp_roll


def test_a_layout_that_blocks_every_grasp_is_still_diagnosed_blocked(sp):
    """The suite's foam flipping com layout: foam_block_a's grasp puts the hand short of its clearance from
    the soda can whichever way round and however it is turned about the fingers' axis (the two turns that
    clear it block the hand at the flip pad, which the same grasp places it on)."""
    from pathlib import Path

    from tbbf_planner.transfer.problem import load_problem

    p = load_problem(Path(__file__).resolve().parents[2] / "problems" / "novel" / "foam_block_flipping_com.yaml")
    plan = build_plan(p)
    blocked = blocked_objects(p, sp.kin, sp, None, plan.grasp_roll)
    assert [(b["object"], b["against"]) for b in blocked] == [("foam_block_a", "soda_can")]
    alt, still = free_grasps(p, sp.kin, sp, plan, blocked)
    assert alt is None and [s["object"] for s in still] == ["foam_block_a"]
    g = still[0]["grasps"]
    assert still[0]["complete"] and len(g) == 2 * (1 + len(GRASP_ROLLS))
    assert {x["roll_rad"] for x in g} == {0.0, *GRASP_ROLLS}
    assert all(not x["trackable"] or x["hand_margin_m"] < -HAND_BLOCK_TOL or "blocks" in x for x in g)
    msg = solve_mod._blocking_message({"blocked_objects": still, "unreachable_keyframes": [], "segments": [],
                                       "families": []})
    assert "the hand at the keyframes of foam_block_a is" in msg and "soda_can" in msg
    assert f"nor any of the {len(g)} grasps checked" in msg
    # with no time left nothing is checked, and the record says the search is incomplete
    _, cut = free_grasps(p, sp.kin, sp, plan, blocked, Budget.begin(0.0))
    assert cut[0]["grasps"] == [] and not cut[0]["complete"]
    assert np.isfinite(still[0]["hand_margin_m"])
