"""The behaviour-cloning baseline: the policy's shapes, a training run that lowers the loss (seeded,
deterministic), the closed-loop rollout to a joint path with the policy's gripper events, the named error
of a missing checkpoint, and the methods' registration. Seconds: one generated demonstration, a few
dozen training steps."""

from __future__ import annotations

import numpy as np
import pytest

from tbbf_planner.baselines import BASELINES, DESCRIPTIONS, METHODS, POLICIES
from tbbf_planner.baselines.bc import (IMAGE_WH, STATE_DIM, VARIANTS, BCRollout, checkpoint_path, gripper_labels,
                                       image_features, load_policy, make_policy, plan_bc)
from tbbf_planner.errors import ModelError, ValidationError


@pytest.fixture(scope="module")
def demo():
    from tbbf_planner.data.generator import generate_demonstration

    return generate_demonstration("paper_stamping", "sim", 2200, index=1)


@pytest.fixture(scope="module")
def arrays(demo):
    from tbbf_planner.baselines.bc_train import demo_arrays

    return demo_arrays(demo)


@pytest.fixture(scope="module")
def trained(arrays, tmp_path_factory):
    """A policy trained 40 steps on one demonstration, saved as the ``bc_st1`` paper-stamping checkpoint."""
    from tbbf_planner.baselines.bc_train import save_policy, train_policy

    net, q_mean, q_std, losses = train_policy([arrays], steps=40, seed=3)
    d = tmp_path_factory.mktemp("bc")
    save_policy(checkpoint_path("bc_st1", "paper_stamping", d), net, q_mean, q_std, {"tasks": ["paper_stamping"]})
    return d, losses


def test_methods_are_registered():
    assert POLICIES == tuple(VARIANTS) == ("bc_st1", "bc_st100", "bc_mt1", "bc_mt100")
    assert all(m in METHODS and DESCRIPTIONS[m] for m in POLICIES)
    assert not set(POLICIES) & set(BASELINES)
    from tbbf_planner.evaluation.harness import EvaluationConfig, method_names

    assert set(POLICIES) <= set(method_names())
    assert EvaluationConfig(method="bc_st100").method == "bc_st100"


def test_forward_shapes():
    import torch

    w, h = IMAGE_WH
    net = make_policy()
    img, state = torch.zeros(3, 4, h, w), torch.zeros(3, STATE_DIM)
    assert tuple(net(img, state).shape) == (3, 8)
    keys = net.encode(img)
    assert tuple(keys.shape) == (3, 64)
    assert bool((keys.abs() <= 1.0 + 1e-6).all())  # spatial-softmax keypoints lie in the image, [-1, 1]
    assert torch.allclose(net.head(keys, state), net(img, state))
    assert sum(p.numel() for p in net.parameters()) * 4 < 600_000  # a few hundred kB of weights


def test_image_features_and_labels(demo, arrays):
    w, h = IMAGE_WH
    f = arrays["image"]
    assert f.shape == (4, h, w) and f.dtype == np.float32
    assert 0.0 <= f[:3].min() and f[:3].max() <= 1.0 and f[:3].std() > 0.02
    assert np.isfinite(f).all() and np.abs(f[3]).max() > 0.1  # the depth channel carries the scene
    with pytest.raises(ValidationError):
        image_features(np.zeros((10, 10)), None)
    g = gripper_labels(demo)
    grasp = next(s for s in demo.segments if s.therblig.code == "G")
    rel = next(s for s in demo.segments if s.therblig.code == "RL")
    assert not g[:grasp.stop].any() and g[grasp.stop:rel.stop].all() and not g[rel.stop:].any()


def test_training_lowers_the_loss_deterministically(arrays, trained):
    from tbbf_planner.baselines.bc_train import train_policy

    _, losses = trained
    assert losses.shape == (40,) and np.isfinite(losses).all()
    assert losses[-10:].mean() < 0.8 * losses[:10].mean()
    _, _, _, again = train_policy([arrays], steps=8, seed=3)  # the same seed: the same first steps
    np.testing.assert_array_equal(again, losses[:8])
    _, _, _, other = train_policy([arrays], steps=8, seed=4)
    assert not np.array_equal(other, losses[:8])


def test_rollout_gives_a_joint_path_with_the_policys_gripper_events(demo, trained):
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import make_problem
    from tbbf_planner.transfer.retarget import build_plan

    folder, _ = trained
    problem = make_problem(demo, new_layout_poses(demo, 0))
    bo = plan_bc(problem, "bc_st1", model_dir=folder)
    plan = build_plan(problem)
    assert bo.ok and bo.path.n_knots == plan.n and bo.stats["frames"] == demo.n_frames
    np.testing.assert_allclose(bo.path.q[0], demo.q[0])
    assert np.abs(np.diff(bo.path.q, axis=0)).max() > 1e-3  # the policy moves the arm
    assert bo.path.meta["method"] == "bc_st1" and bo.path.meta["bc_checkpoint"] == "bc_st1_paper_stamping.pt"
    assert np.all(bo.path.wrench_W == 0.0)
    rec = bo.path.meta["bc_events"]
    assert [(e.at, e.action, e.obj) for e in bo.path.events] == [(r["knot"], r["action"], r["object"]) for r in rec]

    # the events follow the gripper output, read at the segments' last knots (where the retiming times them):
    # a rollout that closes at frame 200 and opens at 400
    from tbbf_planner.baselines.bc import _events
    from tbbf_planner.pipeline import new_scene_of
    from tbbf_planner.robot import PandaKinematics

    kin, scene = PandaKinematics(), new_scene_of(problem)
    q = np.repeat(demo.q[:1], demo.n_frames, 0)
    seg_end = {s.stop - 1 for s in plan.knot_segments}

    def events(closed):
        return _events(BCRollout(q, closed), plan, scene, kin)[0]

    closed = np.zeros(demo.n_frames, bool)
    closed[200:400] = True
    ev = events(closed)
    assert [e.action for e in ev] == ["close", "open"] and ev[0].obj == ev[1].obj
    for e, f in zip(ev, (200, 400)):  # the end of the segment the change falls in
        k = int(e.at)
        assert k in seg_end and plan.frames[k] >= f
        assert plan.seg[k] == plan.seg[min(int(np.searchsorted(plan.frames, f)), plan.n - 1)]
    # a flicker inside one segment is no event; a brief opening inside a grasp does not end it
    s = max(plan.knot_segments[1:-1], key=lambda s: plan.frames[s.stop - 1] - plan.frames[s.start])
    a_, b_ = int(plan.frames[s.start]) + 1, int(plan.frames[s.stop - 1]) - 1
    flick = np.zeros(demo.n_frames, bool)
    flick[a_:b_] = True
    assert events(flick) == []
    hold = np.zeros(demo.n_frames, bool)
    hold[:b_ + 30] = True
    hold[a_:b_] = False
    assert [e.action for e in events(hold)] == ["close", "open"]
    # the path's events survive the retiming in order (one per segment)
    from tbbf_planner.timing.segments import events_by_segment

    assert len(events_by_segment(bo.path)) == len(bo.path.events)


def test_rollout_is_deterministic_and_within_the_joint_range(arrays, trained):
    from tbbf_planner.baselines.bc import rollout
    from tbbf_planner.robot import PandaLimits

    folder, _ = trained
    pol = load_policy(checkpoint_path("bc_st1", "paper_stamping", folder))
    lim = PandaLimits.load(None)
    a = rollout(pol, arrays["image"], arrays["q"][0], 50, lim.q_min, lim.q_max)
    b = rollout(pol, arrays["image"], arrays["q"][0], 50, lim.q_min, lim.q_max)
    assert a.q.shape == (50, 7) and a.closed.shape == (50,)
    np.testing.assert_array_equal(a.q, b.q)
    assert (a.q >= lim.q_min - 1e-12).all() and (a.q <= lim.q_max + 1e-12).all()


def test_missing_checkpoint_is_a_named_error(demo, tmp_path):
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import make_problem

    problem = make_problem(demo, new_layout_poses(demo, 0))
    with pytest.raises(ModelError, match="checkpoint missing") as ei:
        plan_bc(problem, "bc_mt100", model_dir=tmp_path)
    assert ei.value.file == str(tmp_path / "bc_mt100.pt")
    (tmp_path / "bc_mt1.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="not a behaviour-cloning checkpoint"):
        plan_bc(problem, "bc_mt1", model_dir=tmp_path)
    with pytest.raises(ValidationError):
        checkpoint_path("bc_st7", "paper_stamping")
    with pytest.raises(ValidationError):
        checkpoint_path("bc_st1", None)


def test_a_missing_checkpoint_fails_the_method_by_name(demo, tmp_path, monkeypatch):
    import tbbf_planner.baselines.bc as bc
    from tbbf_planner.baselines import run_method
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import make_problem

    monkeypatch.setattr(bc, "MODEL_DIR", tmp_path / "none")
    with pytest.raises(ModelError, match="bc_st100_paper_stamping.pt"):
        run_method("bc_st100", make_problem(demo, new_layout_poses(demo, 0)), tmp_path / "run", simulate=False)


def test_the_shipped_checkpoints_match_their_methods():
    from tbbf_planner.data.tasks import NOVEL_TASKS

    for method, (kind, k) in VARIANTS.items():
        for task in NOVEL_TASKS if kind == "st" else [None]:
            pol = load_policy(checkpoint_path(method, task))
            assert pol.meta["demos_per_task"] == k
            assert pol.meta["tasks"] == ([task] if task else list(NOVEL_TASKS))
            assert all(len(v) == k and min(v) >= 1 for v in pol.meta["indices"].values())  # never index 0
