"""The fresh-problem benchmark's draws and its summaries per demonstration length and task."""


def test_draws_cycle_or_cross_the_seeds():
    from tbbf_planner.transfer.fresh_bench import _draws

    d = _draws(["a", "b"], [7, 8, 9], all_seeds=False)
    assert d == [("a", "sim", 7), ("a", "com", 8), ("b", "sim", 9), ("b", "com", 7)]
    d = _draws(["a"], [7, 8], all_seeds=True)
    assert d == [("a", "sim", 7), ("a", "com", 7), ("a", "sim", 8), ("a", "com", 8)]


def test_group_summary_per_length_and_task_leaves_untimed_rows_out():
    from tbbf_planner.transfer.fresh_bench import group_summary

    rows = [{"task": "t1", "duration_s": 60.0, "status": "solved", "cpu_s": c, "wall_s": c} for c in (1.0, 2.0, 9.0)]
    rows += [{"task": "t2", "duration_s": 60.0, "status": "iteration_limit", "cpu_s": 10.0, "wall_s": 10.0},
             {"task": "t2", "duration_s": 30.0, "status": "solved", "cpu_s": 0.5, "wall_s": 0.5},
             {"task": "t2", "duration_s": 30.0, "status": "generation_failed"}]
    lines = group_summary(rows)
    assert [ln.split()[:2] for ln in lines] == [["30-s", "t2"], ["30-s", "all"], ["60-s", "t1"], ["60-s", "t2"],
                                                ["60-s", "all"]]
    assert "n   3" in lines[2] and "median   2.00" in lines[2] and "max   9.00" in lines[2]
    assert "n   4" in lines[4] and "iteration_limit 1, solved 3" in lines[4] and "max  10.00" in lines[4]
    assert "generation_failed" not in "".join(lines)
