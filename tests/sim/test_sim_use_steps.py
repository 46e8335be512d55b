"""A trajectory whose Use segments do not match the task's Use steps cannot be judged a success."""

from __future__ import annotations

from tbbf_planner.sim.criteria import SuccessCriteria
from tbbf_planner.sim.report import use_step_results


def test_a_split_use_fails_use_steps_and_a_matching_one_passes():
    split = use_step_results(SuccessCriteria(meta={"task": "spoon_tilting", "use_steps": 2, "use_segments": 3}))
    assert [(r.name, r.passed) for r in split] == [("use_steps", False)]
    assert "3 Use segments" in split[0].detail and "2 Use steps" in split[0].detail
    same = use_step_results(SuccessCriteria(meta={"task": "spoon_tilting", "use_steps": 2, "use_segments": 2}))
    assert [(r.name, r.passed) for r in same] == [("use_steps", True)]
    assert use_step_results(SuccessCriteria()) == []  # criteria not from a task's script

