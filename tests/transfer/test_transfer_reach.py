"""Reachable layouts and the warm start: a layout the Panda cannot do is rejected by the benchmark's
sampler and diagnosed by the planner; layouts that used to fail on a planner weakness now solve."""

import numpy as np
import pytest

from tbbf_planner.data.generator import generate_demonstration
from tbbf_planner.evaluation.suite import new_layout_poses, unreachable_objects
from tbbf_planner.transfer import TransferStatus, make_problem, solve


@pytest.fixture(scope="module")
def foam_sim():
    return generate_demonstration("foam_block_flipping", "sim", 0, index=0)


@pytest.fixture(scope="module")
def kin():
    from tbbf_planner.robot import PandaKinematics

    return PandaKinematics()


def test_sampler_redraws_a_layout_whose_flip_is_out_of_reach(foam_sim, kin):
    unchecked = new_layout_poses(foam_sim, 1000, kin=kin, check_transfer=False)
    # the flip-pad lies so far out that one of the two flips would point the hand back at the robot,
    # out of reach whichever way round the pad is taken
    assert unreachable_objects(foam_sim, unchecked, kin) == ["flip_pad"]
    checked = new_layout_poses(foam_sim, 1000, kin=kin)
    assert checked != unchecked
    assert unreachable_objects(foam_sim, checked, kin) == []
    assert checked == new_layout_poses(foam_sim, 1000, kin=kin)  # still a function of the seed
    # a layout that was fine is kept as it was
    demo = generate_demonstration("paper_stamping", "sim", 0, index=0)
    assert new_layout_poses(demo, 1000, kin=kin) == new_layout_poses(demo, 1000, kin=kin, check_transfer=False)


def test_unreachable_flip_is_diagnosed_by_segment_and_family(foam_sim, kin):
    r = solve(make_problem(foam_sim, new_layout_poses(foam_sim, 1000, kin=kin, check_transfer=False)),
              diagnose=False)
    assert r.status is not TransferStatus.SOLVED
    segs = {(s["therblig"], s["object"]) for s in r.blocking["segments"]}
    assert segs & {("U", "flip_pad"), ("RL", "flip_pad")}, r.message
    assert "keyframe_position" in r.blocking["families"]
    unr = {(u["therblig"], u["object"]) for u in r.blocking["unreachable_keyframes"]}
    assert unr & {("U", "flip_pad"), ("RL", "flip_pad")}, r.message
    assert "flip_pad" in r.message


def test_pin_turned_round_and_branch_warm_start_solve_a_far_board():
    """board_rolling sim layout 17 (seed 1017): IK tracking from the demonstration's posture loses the
    path for about 100 knots; the pin is taken the other way round (its grasp's half turn) and the branch
    warm start finds the path. (Generator v6 rolls the two passes either side of the board's centre, so a
    half turn of the board maps them onto each other: it used to be the board that was turned round, at
    layout 0, where every pose is now reachable as it lies.)"""
    demo = generate_demonstration("board_rolling", "sim", 0, index=0)
    p = make_problem(demo, new_layout_poses(demo, 1017))
    r = solve(p, diagnose=False)
    assert r.status is TransferStatus.SOLVED, r.message
    assert abs(abs(r.stats["symmetry_turns"]["rolling_pin"]) - np.pi) < 1e-9


def test_warm_start_branches_reach_what_tracking_loses():
    """board_rolling sim layout 17 (seed 1017), the board at the heading nearest the demonstration's: IK
    tracking from the demonstration's posture loses the path for about 100 knots; the branch warm start
    reaches (nearly) every knot and every contact knot. (Generator v6's pin lies across its strokes:
    at layout 0, taken the other way round, as this test used to, tracking now keeps the path.)"""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.retarget import build_plan
    from tbbf_planner.transfer.warm_start import warm_start

    demo = generate_demonstration("board_rolling", "sim", 0, index=0)
    p = make_problem(demo, new_layout_poses(demo, 1017))
    kin = symbolic_panda().kin
    plan = build_plan(p)
    tracked = kin.ik_track(plan.X_ref, plan.q_demo[0], max_joint_step=1.0)
    Q, ok = warm_start(plan, kin, p.panda_limits(), p.limits.joint_margin)
    assert (~np.asarray(tracked.ok)).sum() > 20
    assert ok.sum() >= plan.n - 5
    contact = np.setdiff1d(np.arange(plan.n), plan.free)
    assert ok[contact].mean() > 0.95


def test_contact_chains_join_a_flip_and_its_release(foam_sim):
    from tbbf_planner.transfer.warm_start import contact_chains
    from tbbf_planner.transfer.retarget import build_plan

    plan = build_plan(make_problem(foam_sim, new_layout_poses(foam_sim, 1010)))
    chains = contact_chains(plan)
    assert [(c.therblig.code, c.obj) for c in chains] == [("G", "foam_block_a"), ("U", "flip_pad"),
                                                          ("G", "foam_block_b"), ("U", "flip_pad")]
    seg = {s.start: s for s in plan.knot_segments}
    for c in chains[1::2]:  # each Use runs straight into its Release: one chain, one IK branch
        assert seg[c.start].therblig.code == "U" and c.stop == seg[seg[c.start].stop].stop
    assert [c.obj for c in contact_chains(plan, "foam_block_b")] == ["foam_block_b"]


def test_warm_start_follows_a_flip_on_another_wrist_branch(foam_sim, kin):
    """foam flipping sim layout 18 (seed 1018): knot-by-knot IK follows the second flip on a branch that
    runs into joint 7's limit in its Release; tracking the Use and Release as one chain from other
    postures finds a branch that does both, and the transfer, infeasible before, solves."""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.grasp_search import choose_symmetry
    from tbbf_planner.transfer.warm_start import contact_chains

    p = make_problem(foam_sim, new_layout_poses(foam_sim, 1018, kin=kin))
    sp = symbolic_panda()
    plan, Q, ok = choose_symmetry(p, sp.kin, None, sp)
    for c in contact_chains(plan):
        assert ok[c.start:c.stop].all(), (c, np.flatnonzero(~ok[c.start:c.stop]) + c.start)
        assert np.abs(np.diff(Q[c.start:c.stop], axis=0)).max() < 1.0
    r = solve(p, diagnose=False)
    assert r.status is TransferStatus.SOLVED, r.message


@pytest.fixture(scope="module")
def foam_com():
    return generate_demonstration("foam_block_flipping", "com", 0, index=0)


def test_symmetry_takes_the_grasp_the_clutter_leaves_free(foam_com, kin):
    """foam flipping com layout 3 (seed 1003): taken at its nearest heading, foam_block_a's leaning grasp
    puts the hand into a distractor beside it (no solver can move it: the keyframe fixes the hand
    relative to the block); the half turn clears it. The planner takes the half turn (it took the
    blocked one, and the transfer was infeasible)."""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.grasp_search import HAND_BLOCK_TOL, blocked_objects, choose_symmetry, turn_check
    from tbbf_planner.transfer.retarget import build_plan

    p = make_problem(foam_com, new_layout_poses(foam_com, 1003, kin=kin))
    sp = symbolic_panda()
    default = build_plan(p).symmetry_turn["foam_block_a"]
    blocked = turn_check(p, sp.kin, "foam_block_a", default, sp)
    other = turn_check(p, sp.kin, "foam_block_a", default + np.pi, sp)
    assert blocked.trackable and blocked.hand_margin < -HAND_BLOCK_TOL and blocked.against
    assert other.trackable and other.hand_margin > 0.0
    # without the sphere model only reachability is checked
    assert turn_check(p, sp.kin, "foam_block_a", default).hand_margin == np.inf
    plan, _, _ = choose_symmetry(p, sp.kin, None, sp)
    a = plan.symmetry_turn.get("foam_block_a", 0.0)
    assert abs((a - default - np.pi + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    assert blocked_objects(p, sp.kin, sp) == []


def test_a_grasp_blocked_whichever_way_round_is_named_with_its_obstacle(foam_com, kin):
    """foam flipping com layout 18 (seed 1018): foam_block_a's grasp puts the hand 46 mm into the soda
    can (58 mm short of its clearance, link 7 included) one way round and 66 mm into the cereal box
    the other."""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.grasp_search import blocked_objects

    p = make_problem(foam_com, new_layout_poses(foam_com, 1018, kin=kin))
    sp = symbolic_panda()
    got = blocked_objects(p, sp.kin, sp)
    assert [b["object"] for b in got] == ["foam_block_a"]
    assert got[0]["against"] == "soda_can" and -0.06 < got[0]["hand_margin_m"] < -0.03
    assert {t["against"] for t in got[0]["turns"]} == {"soda_can", "cereal_box"}
    assert all(t["trackable"] and t["hand_margin_m"] < 0 for t in got[0]["turns"])


def test_alternative_plans_for_a_retry_keep_to_the_grasps_the_clutter_leaves_free(foam_com, kin):
    """The retries after a failed solve (``solve(retries=...)``): other combinations of the boxes' half
    turns, best warm start first, never the grasp of foam_block_a that puts the hand in the cereal box
    (layout 3), never the plan already solved."""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.grasp_search import alternative_plans, choose_symmetry, same_turn, turn_check

    p = make_problem(foam_com, new_layout_poses(foam_com, 1003, kin=kin))
    sp = symbolic_panda()
    plan, _, _ = choose_symmetry(p, sp.kin, None, sp)
    alts = alternative_plans(p, sp.kin, sp, plan, limit=3)
    assert len(alts) == 3
    keys = ("foam_block_a", "flip_pad", "foam_block_b")
    seen = {tuple(round(plan.symmetry_turn.get(k, 0.0) % (2 * np.pi), 6) for k in keys)}
    for alt, Q, ok in alts:
        assert Q.shape == (alt.n, 7) and ok.shape == (alt.n,)
        a = alt.symmetry_turn.get("foam_block_a", 0.0)
        assert turn_check(p, sp.kin, "foam_block_a", a, sp).hand_margin > 0.0
        key = tuple(round(alt.symmetry_turn.get(k, 0.0) % (2 * np.pi), 6) for k in keys)
        assert key not in seen
        seen.add(key)
    assert alternative_plans(p, sp.kin, sp, plan, limit=0) == []
    assert same_turn(np.pi, -np.pi) and not same_turn(0.0, np.pi)


def test_a_grasp_blocked_both_ways_round_is_turned_about_the_fingers(foam_com, kin):
    """foam flipping com layout 9 (seed 1009): foam_block_a's leaning grasp puts the hand into the tissue
    box whichever way round the block is taken. Turned about the fingers' axis (leaning a little less
    or more, :func:`roll_grasps`) the hand clears it at every keyframe; the planner takes such a turn,
    and the object is no longer reported blocked under it. (The transfer was reported infeasible; it
    now solves and succeeds in the simulator.)"""
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.grasp_search import GRASP_ROLLS, HAND_BLOCK_TOL, blocked_objects, choose_symmetry
    from tbbf_planner.transfer.warm_start import warm_start_score

    p = make_problem(foam_com, new_layout_poses(foam_com, 1009, kin=kin))
    sp = symbolic_panda()
    assert [b["object"] for b in blocked_objects(p, sp.kin, sp)] == ["foam_block_a"]
    plan, _, _ = choose_symmetry(p, sp.kin, None, sp)
    assert set(plan.grasp_roll) == {"foam_block_a"} and plan.grasp_roll["foam_block_a"] in GRASP_ROLLS
    _, _, _, short = warm_start_score(plan, sp.kin, p.panda_limits(), p.limits.joint_margin, p, sp)
    assert short <= HAND_BLOCK_TOL
    assert blocked_objects(p, sp.kin, sp, rolls=plan.grasp_roll) == []
