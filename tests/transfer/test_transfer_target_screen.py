"""The turn of the flip pad chosen by whether the arm can follow each block's flip on it
(``transfer.target_screen``), on two fresh end-to-end trials captured with ``conftest.captured_problem``:

- foam sim 1427: block a's flip can be followed only with the pad turned by its half turn (under none of
  block a's grasps at the default turn); the grasp search kept the default and the solve was infeasible
  at U(flip_pad), 88 mm off its path. With the pad turned, block b's rolled grasp solves.
- foam sim 1423: a conflict: block a's flip only with the pad turned, block b's only without (the
  demonstration puts b where a was, turned by a half turn). No turn is kept; nothing is declared
  infeasible before the solve (IK tracking is evidence, not proof).
"""

import math
from pathlib import Path

import pytest

from tbbf_planner.transfer import TransferStatus, solve
from tbbf_planner.transfer.budget import Budget, WorkKin
from tbbf_planner.transfer.grasp_search import choose_symmetry, same_turn
from tbbf_planner.transfer.kinematics import symbolic_panda
from tbbf_planner.transfer.retarget import build_plan
from tbbf_planner.transfer.target_screen import restricted_turns, target_turns
from tbbf_planner.transfer.warm_start import IKMemo

HERE = Path(__file__).parent
SIM_1427, SIM_1423 = HERE / "pad_turn_foam_sim_1427.json", HERE / "pad_conflict_foam_sim_1423.json"
PAD, A, B = "flip_pad", "foam_block_a", "foam_block_b"


@pytest.fixture(scope="module")
def sp():
    return symbolic_panda()


def _screen(prob, sp):
    whole = Budget.begin(30.0)
    kin = IKMemo(WorkKin(sp.kin, whole))
    return target_turns(prob, kin, whole), kin, whole


def test_the_pad_is_kept_to_the_turn_under_which_both_flips_can_be_followed(captured_problem, sp):
    prob = captured_problem(SIM_1427)
    (screen,), kin, whole = _screen(prob, sp)
    assert screen.target == PAD and screen.complete and not screen.conflict
    default = build_plan(prob).symmetry_turn.get(PAD, 0.0)
    assert len(screen.turns) == 2 and len(screen.kept) == 1
    assert not same_turn(screen.kept[0], default)  # the default turn serves block a under none of its grasps
    at_default = next(per for t, per in screen.turns.items() if same_turn(t, default))
    assert at_default[A] is None
    assert all(g is not None for g in screen.turns[screen.kept[0]].values())
    restrict = restricted_turns([screen])
    plan, _, _ = choose_symmetry(prob, kin, build_plan(prob), sp, whole.until(0.3), restrict)
    assert same_turn(plan.symmetry_turn.get(PAD, 0.0), screen.kept[0])


def test_a_pad_turn_conflict_is_reported_not_declared_infeasible(captured_problem, sp):
    prob = captured_problem(SIM_1423)
    (screen,), _, _ = _screen(prob, sp)
    assert screen.conflict and not screen.kept
    # each turn serves one block: under one, block a has no grasp whose flip IK follows; under the other, b
    served = {t: {k for k, v in per.items() if v is not None} for t, per in screen.turns.items()}
    assert any(A not in s for s in served.values())
    assert restricted_turns([screen]) == {}  # nothing narrowed: the search and the solver decide
    d = screen.to_dict()
    assert d["conflict"] and d["kept_turns_rad"] == [] and len(d["turns"]) == 2


def test_the_solve_turns_the_pad_and_solves(captured_problem):
    """End to end on the trial's budget (30 ws). Before: infeasible at U(flip_pad) with the pad unturned."""
    prob = captured_problem(SIM_1427)
    r = solve(prob)
    assert r.status is TransferStatus.SOLVED, r.message
    screen = r.stats["target_screen"][0]
    assert len(screen["kept_turns_rad"]) == 1
    assert math.isclose(abs(math.remainder(r.stats["symmetry_turns"].get(PAD, 0.0) - screen["kept_turns_rad"][0],
                                           2 * math.pi)), 0.0, abs_tol=1e-9)
