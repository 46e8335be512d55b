"""The judge measures the demonstration's effects on the demonstration's own labelled segments, not on
the segments the planner was given: a predicted segmentation that splits a Use is judged against the Uses
the demonstration really had, and fails ``use_steps`` instead of being judged on its own terms."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.scene import Scene
from tbbf_planner.sim.effects import demo_effects
from tbbf_planner.therbligs import Therblig


@pytest.fixture(scope="module")
def demo():
    from tbbf_planner.robot import PandaKinematics

    return generate_demonstration("paper_stamping", "sim", 0, kin=PandaKinematics(),
                                  config=GeneratorConfig(render_image=False, duration=40.0))


def _split_first_use(segs):
    """The segments with the first Use cut in two halves (as a segmenter that split a press might)."""
    k = next(i for i, s in enumerate(segs) if s.therblig is Therblig.USE)
    s = segs[k]
    mid = (s.start + s.stop) // 2
    return [*segs[:k], replace(s, stop=mid), replace(s, start=mid), *segs[k + 1:]]


def _traj(demo, segs):
    from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

    seg_idx = np.zeros(demo.n_frames, dtype=np.int64)
    events = []
    for i, s in enumerate(segs):
        seg_idx[s.start:s.stop] = i
        at = float(demo.t[min(s.stop, demo.n_frames - 1)])
        if s.therblig is Therblig.GRASP:
            events.append(GripperEvent(at, "close", s.obj))
        elif s.therblig is Therblig.RELEASE:
            events.append(GripperEvent(at, "open", segs[i - 1].obj if s.obj is None else s.obj))
    z = np.zeros_like(demo.q)
    return TimedTrajectory(demo.t, demo.q, z, z, seg_idx, tuple(segs), tuple(events))


def test_the_judge_takes_the_demonstrations_labels_over_the_planners_segments(demo):
    from tbbf_planner.pipeline import judge_segments
    from tbbf_planner.transfer.problem import make_problem

    split = _split_first_use(demo.segments)
    problem = make_problem(demo, Scene.from_dict(demo.scene), segments=split)
    assert sum(s.therblig is Therblig.USE for s in problem.segments) == \
        sum(s.therblig is Therblig.USE for s in demo.segments) + 1
    segs, origin = judge_segments(problem)
    assert origin == "labels" and [(s.start, s.stop, s.obj) for s in segs] == \
        [(s.start, s.stop, s.obj) for s in demo.segments]

    unbound = replace(demo, meta={k: v for k, v in demo.meta.items() if k != "segments"})
    problem = make_problem(unbound, Scene.from_dict(demo.scene), segments=split)
    segs, origin = judge_segments(problem)
    assert origin == "planned" and len(segs) == len(split)


def test_a_split_use_against_the_true_effects_fails_use_steps(demo):
    from tbbf_planner.sim.report import use_step_results
    from tbbf_planner.sim.task_criteria import criteria_for_task

    scene, eff = Scene.from_dict(demo.scene), demo_effects(demo)
    whole = criteria_for_task("paper_stamping", scene, _traj(demo, demo.segments), effects=eff)
    assert [r.passed for r in use_step_results(whole)] == [True]
    assert whole.effects and [b.obj for b in whole.use_bands] == [u["object"] for u in eff["uses"]]

    split = criteria_for_task("paper_stamping", scene, _traj(demo, _split_first_use(demo.segments)), effects=eff)
    res = use_step_results(split)
    assert [r.passed for r in res] == [False] and "demonstration" in res[0].detail
    assert not split.use_bands and not split.effects  # nothing is judged on unmatched Uses
    assert split.placements  # the final poses are still judged
