"""The grasp search's remembered inverse kinematics (:class:`~tbbf_planner.transfer.warm_start.IKMemo`):
the same answers as the model's own IK, bit for bit, on single calls and on whole branch warm starts."""

from pathlib import Path

import numpy as np
import pytest

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


@pytest.fixture(scope="module")
def sp():
    from tbbf_planner.transfer.kinematics import symbolic_panda

    return symbolic_panda()


def _same(a, b) -> bool:
    return (a.status == b.status and np.array_equal(a.q, b.q) and a.position_error == b.position_error
            and a.rotation_error == b.rotation_error and a.iterations == b.iterations and a.restarts == b.restarts)


def test_memo_answers_as_the_model_and_hands_out_copies(sp):
    from tbbf_planner.transfer.warm_start import IKMemo

    kin = sp.kin
    memo = IKMemo(kin)
    q = np.array([0.1, -0.6, 0.2, -2.2, 0.1, 1.8, 0.6])
    X = kin.fk(q)
    X_far = X.copy()
    X_far[:3, 3] += [0.9, 0.0, 0.0]  # out of reach: the restarts run
    for target, q0, kw in ((X, q + 0.05, {}), (X, None, {"restarts": 0, "max_iters": 15}),
                           (X_far, q, {"restarts": 3})):
        first = memo.ik(target, q0, **kw)
        assert _same(first, kin.ik(target, q0, **kw))
        misses = memo.misses
        first.q[:] = 99.0  # a caller's change to its answer does not reach the memory
        again = memo.ik(target, q0, **kw)
        assert memo.misses == misses and memo.hits >= 1
        assert _same(again, kin.ik(target, q0, **kw))
    assert not memo.ik(X_far, q, restarts=3).ok
    # other options are another call
    n = memo.misses
    memo.ik(X, q + 0.05, max_iters=5)
    assert memo.misses == n + 1
    # a generator's state changes the answer: never remembered
    n = len(memo._memo)
    memo.ik(X_far, q, restarts=2, rng=np.random.default_rng(3))
    assert len(memo._memo) == n
    assert memo.lower is kin.lower  # every other attribute is the model's


def test_branch_warm_starts_are_bit_identical_with_the_memo(sp):
    """A layout whose stamp the tracked IK loses (the multi-branch warm start runs): the warm starts of two
    symmetry turns of the stamp, scored one after the other through one memo, equal those of the model's
    own IK, and the second repeats some of the first's calls."""
    from tbbf_planner.transfer import load_problem
    from tbbf_planner.transfer.retarget import build_plan
    from tbbf_planner.transfer.warm_start import IKMemo, warm_start_score

    prob = load_problem(PROBLEMS / "paper_stamping_sim_unreachable.yaml")
    lim, margin = prob.panda_limits(), prob.limits.joint_margin
    memo = IKMemo(sp.kin)
    plans = [build_plan(prob), build_plan(prob, {"stamp": -1.5209973757405795})]
    for i, plan in enumerate(plans):
        hits = memo.hits
        a = warm_start_score(plan, sp.kin, lim, margin, prob, sp)
        b = warm_start_score(plan, memo, lim, margin, prob, sp)
        assert a[0] == b[0] and a[3] == b[3]
        assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
        assert memo.misses > 0
        if i:
            assert memo.hits > hits  # the knots the turn leaves alone: answered from memory
