"""The transfer benchmark's problem set and its per-length summary (the figures the timing target is
read from)."""

import numpy as np
import pytest

from tbbf_planner.transfer.benchmark import FIXED_OFFSET, duration_summary, stamp_offsets


def test_stamp_offsets_are_seeded_and_start_with_the_fixed_one():
    a, b = stamp_offsets(5), stamp_offsets(5)
    assert a == b and a[0] == FIXED_OFFSET and len(set(a)) == 5
    assert stamp_offsets(1) == [FIXED_OFFSET] and stamp_offsets(3) == a[:3]
    assert all(abs(x) <= 0.06 and abs(y) <= 0.06 and abs(t) <= 0.4 for x, y, t in a[1:])


def test_duration_summary_is_the_median_over_every_problem_of_a_length():
    rows = [{"problem": p, "method": m, "status": st, "total_s": t, "cpu_s": t}
            for p, m, st, t in (("a60", "planner/casadi", "solved", 0.4), ("b60", "planner/casadi", "solved", 1.0),
                                ("c60", "planner/casadi", "infeasible", 0.3), ("a60", "rigid", "-", 0.01),
                                ("a30", "planner/casadi", "solved", 0.2))]
    lines = duration_summary(rows, {"a60": 59.9, "b60": 60.0, "c60": 60.1, "a30": 30.0})
    assert len(lines) == 2 and lines[0].startswith("30-s") and lines[1].startswith("60-s")
    assert "median total 0.400 s (range 0.300-1.000)" in lines[1] and "over 3 problems; 2/3 solved" in lines[1]


def test_fresh_problems_are_the_suites_unfiltered_layouts_and_summarised():
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer.fresh_bench import fresh_problem, summary
    from tbbf_planner.transfer.problem import _generated

    prob = fresh_problem("paper_stamping", "sim", 101)
    poses = new_layout_poses(_generated("paper_stamping", "sim", 101, 0, 60.0), 101, check_transfer=False)
    assert prob.demo.meta["seed"] == 101
    for name, (x, y, yaw) in poses.items():
        X = prob.X_WO_new[name]
        assert (X[0, 3], X[1, 3]) == pytest.approx((x, y), abs=1e-9) and np.arctan2(X[1, 0], X[0, 0]) == pytest.approx(yaw)
    s = summary([{"status": "solved", "cpu_s": 1.0, "wall_s": 2.0}, {"status": "infeasible", "cpu_s": 3.0, "wall_s": 4.0}])
    assert s["statuses"] == {"solved": 1, "infeasible": 1}
    assert s["cpu_s"]["median"] == 2.0 and s["cpu_s"]["max"] == 3.0 and s["wall_s"]["p95"] == pytest.approx(3.9)
