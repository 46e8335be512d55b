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


class _Result:
    """What the benchmarks read of a transfer's result."""

    def __init__(self, q):
        import types

        from tbbf_planner.transfer.solve import TransferStatus

        self.status = TransferStatus.SOLVED
        self.path = None if q is None else types.SimpleNamespace(q=q)
        self.stats = {"time_used_s": 1.25, "attempts": 1}
        self.message = "ok"
        self.report = None


def test_path_digest_is_bit_for_bit():
    import numpy as np

    from tbbf_planner.transfer.fresh_bench import path_digest

    q = np.linspace(0.0, 1.0, 14).reshape(2, 7)
    other = q.copy()
    other[1, 3] = np.nextafter(other[1, 3], 2.0)  # one bit
    assert path_digest(_Result(q).path) == path_digest(_Result(q.copy()).path)
    assert path_digest(_Result(other).path) != path_digest(_Result(q).path)
    assert path_digest(None) == "-"


def test_time_clock_reaches_solve_and_the_tables(monkeypatch, tmp_path):
    import importlib
    import json

    import numpy as np
    import pytest

    from tbbf_planner.transfer import fatrop_bench, fresh_bench

    solve_mod = importlib.import_module("tbbf_planner.transfer.solve")

    seen = []

    def fake_solve(problem, **opts):
        seen.append(opts)
        return _Result(np.zeros((3, 7)))

    monkeypatch.setattr(solve_mod, "solve", fake_solve)
    monkeypatch.setattr(fresh_bench, "fresh_problem", lambda task, sc, seed, duration=60.0: object())
    fresh_bench.main(["--seeds", "5", "--time-limit", "7", "--time-clock", "cpu", "--out", str(tmp_path)])
    assert seen and all(o == {"time_limit": 7.0, "time_clock": "cpu"} for o in seen)
    rows = json.loads((tmp_path / "fresh_bench.json").read_text())["rows"]
    assert {r["work_ws"] for r in rows} == {1.25} and len({r["path_sha1"] for r in rows}) == 1
    assert "Budget clock: cpu" in (tmp_path / "fresh_bench.md").read_text()
    seen.clear()
    fresh_bench.main(["--seeds", "5", "--out", str(tmp_path)])
    assert seen and all(o == {} for o in seen)  # solve's own default clock

    fat = []
    monkeypatch.setattr(fatrop_bench, "run_one", lambda name, prob, solver, opts: fat.append(opts) or
                        {"problem": name, "solver": solver, "status": "solved", "cpu_s": 1.0, "iterations": 3,
                         "raw_status": "-", "cost": 0.0, "max_violation": 0.0, "worst_family": "-", "knots": 3,
                         "same_verdict": ""})
    fatrop_bench.main(["--seeds", "5", "--time-clock", "wall", "--out", str(tmp_path)])
    assert fat and all(o["all"] == {"time_clock": "wall"} for o in fat)
    assert "budget clock wall" in (tmp_path / "fatrop_bench.md").read_text()
    with pytest.raises(SystemExit):
        fresh_bench.main(["--seeds", "5", "--time-clock", "sundial"])
