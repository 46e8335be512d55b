"""The success benchmark's bookkeeping: cached runs are not redone, shards split the uncached runs."""

from __future__ import annotations

import json

from tbbf_planner.evaluation import benchmark


def _fake_run(calls):
    def run_one(task, scenario, layout, out):
        calls.append((task, scenario, layout))
        return {"task": task, "scenario": scenario, "layout": layout, "success": layout % 2 == 0,
                "transfer": "solved", "timing": "ok", "simulation": "success", "plan_s": 0.1, "retime_s": 0.1,
                "sim_wall_s": 1.0, "sim_cpu_s": 0.9, "wall_s": 1.2, "duration_s": 10.0, "demo_duration_s": 20.0,
                "failed_criteria": "", "failed_stage": ""}
    return run_one


def test_shards_split_the_runs_and_the_cache_is_reused(tmp_path, monkeypatch):
    calls: list = []
    monkeypatch.setattr(benchmark, "run_one", _fake_run(calls))
    tasks, scen = ["board_rolling", "spoon_tilting"], ("sim", "com")
    a = benchmark.run_benchmark(3, tmp_path, tasks, scen, shard=(0, 2))
    b = benchmark.run_benchmark(3, tmp_path, tasks, scen, shard=(1, 2))
    assert len(calls) == 12 and len(set(calls)) == 12  # every run once, split between the shards
    assert len(a) == 6 and len(b) == 12
    calls.clear()
    rows = benchmark.run_benchmark(3, tmp_path, tasks, scen)
    assert calls == [] and len(rows) == 12
    table = benchmark._table(rows)
    assert sum(r["runs"] for r in table) == 12 and sum(r["success"] for r in table) == 8
    assert json.loads((tmp_path / "runs" / "board_rolling_sim_000.json").read_text())["layout"] == 0


def test_a_crashed_run_is_a_result(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(benchmark, "run_one", boom)
    (row,) = benchmark.run_benchmark(1, tmp_path, ["board_rolling"], ("sim",))
    assert not row["success"] and "solver exploded" in row["failed_stage"]


def test_the_table_reads_simulation_speed_from_cpu_time_where_recorded():
    base = {"task": "board_rolling", "scenario": "sim", "success": True, "transfer": "solved", "plan_s": 0.1,
            "retime_s": 0.1, "sim_wall_s": 10.0, "duration_s": 20.0, "demo_duration_s": 40.0, "failed_stage": ""}
    rows = [dict(base, layout=0, sim_cpu_s=5.0), dict(base, layout=1, sim_cpu_s=8.0),
            dict(base, layout=2)]  # cached before sim_cpu_s was recorded
    (r,) = benchmark._table(rows)
    assert r["median_sim_speed_x"] == 2.0  # 20 s of trajectory in 10 s of wall clock
    assert r["median_sim_speed_cpu_x"] == (4.0 + 2.5) / 2  # the two runs with CPU time only


def test_a_seed_0_run_is_the_harness_trial_with_the_demonstration_seed_fixed(tmp_path, monkeypatch):
    """The continuity table runs the harness's trial code: demonstration seed 0, layout seed 1000 + layout,
    layouts filtered by the planner's reachability check, ground-truth segments and poses."""
    from tbbf_planner.evaluation import harness

    seen = []

    def fake_trial(trial, config, folder, **kw):
        seen.append((trial, config, folder))
        row = harness._blank_row(trial, config)
        row.update(success=True, transfer="solved", timing="ok", simulation="success", solve_s=0.5,
                   blocked_by="stamp:paper")
        return row

    monkeypatch.setattr(harness, "run_trial", fake_trial)
    row = benchmark.run_one("paper_stamping", "com", 7, tmp_path / "w")
    (trial, config, folder), = seen
    assert (trial.task, trial.scenario, trial.demonstration_seed, trial.layout_seed_used) == ("paper_stamping", "com",
                                                                                              0, 1007)
    assert (config.segments, config.poses, config.layouts) == ("oracle", "oracle", "planner")
    assert folder == tmp_path / "w"
    assert row["layout"] == 7 and row["success"] and row["plan_s"] == 0.5 and row["blocked_by"] == "stamp:paper"
    assert set(row) >= {"transfer", "timing", "simulation", "retime_s", "sim_wall_s", "sim_cpu_s", "wall_s",
                        "duration_s", "demo_duration_s", "failed_criteria", "failed_stage"}
