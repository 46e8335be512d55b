"""The evaluation harness (``tbbf evaluate``): trials reproducible from their seed, named errors for bad
arguments, attribution of failures to the first stage that failed, sharding and caching, the tables, and
real trials through the whole pipeline (planned, not simulated, to stay fast; one killed by its cap)."""

from __future__ import annotations

import csv
import json
import math

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation import harness, tables
from tbbf_planner.evaluation.cli import parse_seeds
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, attribute, plan_trials, run_evaluation


# ----------------------------------------------------------------------------- seeds and arguments
def test_a_trial_is_a_function_of_task_scenario_and_seed():
    a, b = Trial("paper_stamping", "sim", 3), Trial("paper_stamping", "sim", 3)
    assert a.to_dict() == b.to_dict() and a.lighting() == b.lighting()
    assert Trial.from_dict(a.to_dict()).to_dict() == a.to_dict()
    others = [Trial("paper_stamping", "com", 3), Trial("paper_stamping", "sim", 4), Trial("board_rolling", "sim", 3)]
    seen = {(a.demonstration_seed, a.layout_seed_used, a.lighting_seed)}
    for t in others:  # every stream differs between trials, and the three streams of a trial differ
        seen.add((t.demonstration_seed, t.layout_seed_used, t.lighting_seed))
        assert t.demonstration_seed != a.demonstration_seed and t.layout_seed_used != a.layout_seed_used
    assert len(seen) == 4 and len({a.demonstration_seed, a.layout_seed_used, a.lighting_seed}) == 3
    fixed = Trial("paper_stamping", "sim", 3, demo_seed=0, layout_seed=1003)  # the seed-0 continuity table
    assert fixed.demonstration_seed == 0 and fixed.layout_seed_used == 1003


@pytest.mark.parametrize("kwargs, field", [({"poses": "gt"}, "--poses"), ({"segments": "gt"}, "--segments"),
                                           ({"layouts": "any"}, "--layouts"), ({"cap_s": 0.0}, "--cap"),
                                           ({"cpu_cap_s": math.inf}, "--cpu-cap"),
                                           ({"max_iter": 0}, "--max-iter")])
def test_bad_modes_are_named_errors(kwargs, field):
    with pytest.raises(ValidationError) as exc:
        EvaluationConfig(**kwargs)
    assert exc.value.field == field and exc.value.expected


@pytest.mark.parametrize("args, field", [(("no_such_task", "sim", 0), "--tasks"), (("paper_stamping", "real", 0),
                                         "--scenarios"), (("paper_stamping", "sim", -1), "--seeds")])
def test_bad_trials_are_named_errors(args, field):
    with pytest.raises(ValidationError) as exc:
        Trial(*args)
    assert exc.value.field == field


def test_the_verb_refuses_bad_arguments_with_exit_status_2(tmp_path, capsys):
    from tbbf_planner.cli import main

    for extra in (["--seeds", "4:2"], ["--tasks", "novel,juggling"],
                  ["--seeds", "0:3", "--trials", "2"]):
        assert main(["evaluate", *extra, "-o", str(tmp_path / "x")]) == 2
        assert "tbbf: error: field '--" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # refused before anything ran or was written


def test_seed_arguments():
    assert parse_seeds("3:6", None) == [3, 4, 5]
    assert parse_seeds("3:6", 3) == [3, 4, 5]
    assert parse_seeds("7", 2) == [7, 8] and parse_seeds(None, 2) == [0, 1] and len(parse_seeds(None, None)) == 10
    for text, n in (("6:3", None), ("a:b", None), ("1:2:3", None), ("0:4", 3), ("-1:2", None)):
        with pytest.raises(ValidationError) as exc:
            parse_seeds(text, n)
        assert exc.value.field in ("--seeds", "--trials")
    with pytest.raises(ValidationError):
        plan_trials(["paper_stamping"], ["sim"], [])


# ----------------------------------------------------------------------------- attribution and tables
def _row(**kw):
    row = harness._blank_row(Trial("paper_stamping", "sim", kw.pop("seed", 0)), EvaluationConfig())
    row.update(kw)
    return row


def test_failures_are_attributed_to_the_first_stage_that_failed():
    ok = _row(success=True, verdict="success", transfer="solved", timing="ok", simulation="success")
    assert attribute(ok) == {"failed_stage": "", "failure": ""}
    blocked = _row(transfer="infeasible", blocked=True, blocked_by="stamp:paper", timing="skipped")
    assert attribute(blocked)["failed_stage"] == "transfer" and "blocked: stamp:paper" in attribute(blocked)["failure"]
    slow = _row(transfer="solved", timing="failed")
    assert attribute(slow)["failed_stage"] == "timing"
    over = _row(transfer="solved", timing="ok", limit_violations="jerk joint 4", simulation="success")
    assert attribute(over) == {"failed_stage": "timing", "failure": "limits violated: jerk joint 4"}
    sim = _row(transfer="solved", timing="limits_slowed", simulation="failed", failed_criteria="object_pose;force")
    assert attribute(sim) == {"failed_stage": "simulation", "failure": "failed: object_pose;force"}
    planned = _row(transfer="solved", timing="ok", simulation="skipped")
    assert attribute(planned)["failed_stage"] == ""
    refused = _row(failed_stage="layout", failure="could not place object 'paper'")
    assert attribute(refused)["failed_stage"] == "layout"


def test_wilson_interval():
    lo, hi = tables.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = tables.wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    assert tables.wilson_interval(0, 10)[0] == 0.0 and all(math.isnan(v) for v in tables.wilson_interval(0, 0))
    with pytest.raises(ValueError):
        tables.wilson_interval(3, 2)


def _fake_runner(calls):
    """Rows by seed: 0 success, 1 blocked, 2 a simulation failure, 3 a timeout in the transfer."""
    def run(trial, config, folder):
        calls.append(trial.key)
        s = trial.seed % 4
        row = _row(seed=trial.seed, success=s == 0, verdict=["success", "infeasible", "failed", "timeout"][s],
                   transfer="solved" if s in (0, 2) else ("infeasible" if s == 1 else "skipped"),
                   timing="ok" if s in (0, 2) else "skipped", simulation=["success", "skipped", "failed", "skipped"][s],
                   blocked=s == 1, blocked_by="stamp:ink_pad" if s == 1 else "", solve_s=float(1 + trial.seed),
                   sim_rtf=0.5 if s in (0, 2) else float("nan"), failed_criteria="force" if s == 2 else "",
                   failed_stage="transfer" if s == 3 else "", failure="timeout: cap" if s == 3 else "")
        row.update(task=trial.task, scenario=trial.scenario, **attribute(row))
        return row
    return run


def test_shards_split_the_trials_the_cache_resumes_and_the_tables_count(tmp_path):
    calls: list = []
    trials = plan_trials(["paper_stamping", "spoon_tilting"], ["sim", "com"], range(4))
    cfg = EvaluationConfig()
    seen = []
    a = run_evaluation(trials, cfg, tmp_path, shard=(0, 2), runner=_fake_runner(calls),
                       progress=lambda d, n, r: seen.append((d, n)))
    b = run_evaluation(trials, cfg, tmp_path, shard=(1, 2), runner=_fake_runner(calls))
    assert len(calls) == 16 and len(set(calls)) == 16 and len(a) == 8 and len(b) == 16
    assert seen[0] == (0, 8) and seen[-1] == (8, 8)
    calls.clear()
    rows = run_evaluation(trials, cfg, tmp_path, runner=_fake_runner(calls))
    assert calls == [] and [r["seed"] for r in rows] == [t.seed for t in trials]
    summary = {(s["task"], s["scenario"]): s for s in tables.summarise(rows)}
    s = summary[("paper_stamping", "sim")]
    counts = (s["trials"], s["success"], s["blocked"], s["fail_transfer"], s["fail_simulation"], s["timeouts"])
    assert counts == (4, 1, 1, 1, 1, 1)
    assert s["solve_median_s"] == pytest.approx(2.5) and s["solve_max_s"] == 4.0
    assert summary[("all", "com")]["trials"] == 8 and summary[("all", "com")]["success"] == 2
    csv_path, md_path = tables.write_tables(rows, tmp_path, planned=len(trials), config=cfg.to_dict(),
                                            machine="test box")
    with open(csv_path) as fh:
        assert len(list(csv.DictReader(fh))) == 16
    md = md_path.read_text()
    assert "Machine: test box." in md and "1/4 = 25.0 % [4.6, 69.9]" in md and "16 of 16 trials done" in md


def test_an_output_folder_keeps_its_modes(tmp_path):
    trials = plan_trials(["paper_stamping"], ["sim"], [0])
    run_evaluation(trials, EvaluationConfig(), tmp_path, runner=_fake_runner([]))
    with pytest.raises(ValidationError) as exc:
        run_evaluation(trials, EvaluationConfig(segments="predict"), tmp_path, runner=_fake_runner([]))
    assert exc.value.field == "segments"
    with pytest.raises(ValidationError) as exc:  # images from another renderer are other trials
        run_evaluation(trials, EvaluationConfig(renderer="raycast"), tmp_path, runner=_fake_runner([]))
    assert exc.value.field == "renderer"
    with pytest.raises(ValidationError) as exc:
        run_evaluation(trials, EvaluationConfig(), tmp_path, shard=(2, 2))
    assert exc.value.field == "--shard"


# ----------------------------------------------------------------------------- real trials
def test_a_real_trial_through_the_cli_is_reproducible_from_its_seed(tmp_path):
    """One trial through ``tbbf evaluate`` (planned and retimed, not simulated): the tables are written, the
    row counts no success, and the trial's layout and demonstration are drawn again from its seed alone."""
    from tbbf_planner.cli import main
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.suite import new_layout_poses

    out = tmp_path / "ev"
    assert main(["evaluate", "--tasks", "paper_stamping", "--scenarios", "sim", "--seeds", "5:6", "--no-sim",
                 "-o", str(out)]) == 0
    with open(out / "trials.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["success"] == "False" and row["simulation"] == "skipped"
    assert row["transfer"] == "solved" and row["verdict"] == "planned" and float(row["solve_s"]) > 0
    assert "not simulated" in (out / "summary.md").read_text()
    t = Trial("paper_stamping", "sim", 5)
    assert int(row["demo_seed"]) == t.demonstration_seed and int(row["layout_seed"]) == t.layout_seed_used
    folder = out / "trials" / t.key
    demo = generate_demonstration(t.task, t.scenario, t.demonstration_seed, index=0)
    assert json.loads((folder / "new_poses.json").read_text()) == new_layout_poses(demo, t.layout_seed_used,
                                                                                 layouts="geometric")
    assert (folder / "run" / "trajectory.npz").is_file() and (folder / "problem.yaml").is_file()


@pytest.mark.parametrize("caps, which", [({"cap_s": 1.0}, "the 1 s wall-clock cap"),
                                         ({"cpu_cap_s": 1.0}, "the 1 s CPU cap")])
def test_a_trial_past_its_cap_is_stopped_and_counted(tmp_path, caps, which):
    trials = plan_trials(["paper_stamping"], ["com"], [0])
    (row,) = run_evaluation(trials, EvaluationConfig(**caps), tmp_path)
    assert row["verdict"] == "timeout" and not row["success"] and row["failed_stage"] in harness.STAGES
    assert which in row["failure"] and row["wall_s"] < 60


def test_a_real_failed_transfer_is_attributed(tmp_path):
    """The transfer's solver stopped after one iteration: the trial fails in the transfer stage, with the
    transfer's own status as the reason, and the later stages are skipped."""
    row = harness.run_trial(Trial("paper_stamping", "sim", 0), EvaluationConfig(simulate=False, max_iter=1),
                            tmp_path / "t")
    assert not row["success"] and row["failed_stage"] == "transfer"
    assert row["transfer"] != "solved" and row["transfer"] in row["failure"] and row["timing"] == "skipped"


def test_predicted_segments_come_with_their_frame_accuracy():
    """``--segments predict``: the shipped MGSF segments a fresh demonstration; its frame accuracy against
    the generator's labels is recorded (and is that of a working segmenter, not a constant)."""
    from tbbf_planner.data.generator import generate_demonstration

    t = Trial("spoon_tilting", "com", 2)
    demo = generate_demonstration(t.task, t.scenario, t.demonstration_seed, index=0)
    row = harness._blank_row(t, EvaluationConfig(segments="predict"))
    segs = harness._segments(demo, EvaluationConfig(segments="predict"), row)
    assert len(segs) == row["n_segments"] >= 5 and segs[0].start == 0 and segs[-1].stop == demo.n_frames
    assert 0.7 < row["segment_frame_accuracy"] <= 1.0
    oracle = harness._blank_row(t, EvaluationConfig())
    assert harness._segments(demo, EvaluationConfig(), oracle) is None and oracle["n_segments"] == len(demo.segments)
