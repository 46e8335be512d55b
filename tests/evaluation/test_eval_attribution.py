"""Failure attribution by oracle substitution: a trial that fails because of a known module is attributed to
it (fake trials through the ``runner`` seam; a real trial with a corrupted segmentation injected through
the segmenter, opt-in with TBBF_HEAVY_TESTS=1), the first rescuing module in pipeline order is named, an
unrescued failure keeps its first failed stage, and the failure table counts by the paper's categories."""

from __future__ import annotations

import csv
import os

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation import attribution, harness
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, attribute, plan_trials, run_evaluation


def _registered_allowed() -> bool:
    try:
        EvaluationConfig(poses="registered")
    except ValidationError:
        return False
    return True


class ModuleRunner:
    """Fake trials: seed % 4 == 0 succeeds; 1 fails in the simulation unless the segments are the labels; 2
    fails in the simulation whatever the modes; 3 fails in the transfer whatever the modes."""

    def __init__(self):
        self.calls = []

    def __call__(self, trial, config, folder):
        self.calls.append((trial.key, config.segments, config.poses))
        s = trial.seed % 4
        ok = s == 0 or (s == 1 and config.segments == "oracle")
        row = harness._blank_row(trial, config)
        row.update(segment_frame_accuracy=0.6 if config.segments == "predict" else float("nan"))
        if s == 3:
            row.update(transfer="infeasible", failure="infeasible: casadi")
        else:
            row.update(success=ok, verdict="success" if ok else "failed", transfer="solved", timing="ok",
                       simulation="success" if ok else "failed", failed_criteria="" if ok else "object_pose")
        row.update(attribute(row))
        return row


def _evaluate(tmp_path, config, runner, seeds=range(4)):
    trials = plan_trials(["paper_stamping"], ["sim"], seeds)
    rows = run_evaluation(trials, config, tmp_path, runner=runner)
    return trials, rows


def test_a_failure_the_true_segments_rescue_is_the_segmentations(tmp_path):
    runner = ModuleRunner()
    cfg = EvaluationConfig(segments="predict")
    trials, rows = _evaluate(tmp_path, cfg, runner)
    fails = attribution.attribute_failures(trials, cfg, tmp_path, rows, runner=runner, workers=2)
    by_seed = {f["seed"]: f for f in fails}
    assert sorted(by_seed) == [1, 2, 3]  # seed 0 succeeded
    assert by_seed[1]["cause"] == "segmentation" and by_seed[1]["category"] == "therblig segmentation"
    assert by_seed[1]["rescued_by"] == "segmentation" and by_seed[1]["segment_frame_accuracy"] == 0.6
    assert by_seed[1]["tried"] == "segmentation;binding"
    # seed 2 fails in the simulation whatever the segments: the stage stands
    assert by_seed[2]["cause"] == "simulation" and by_seed[2]["category"] == "others" and by_seed[2]["rescued_by"] == ""
    assert by_seed[3]["cause"] == "transfer" and by_seed[3]["category"] == "trajectory planning"
    assert {c[0] for c in runner.calls if c[1] == "oracle"} == {t.key for t in trials if t.seed != 0}
    # the re-runs are cached: attributing again runs nothing
    n = len(runner.calls)
    again = attribution.attribute_failures(trials, cfg, tmp_path, rows, runner=runner)
    assert len(runner.calls) == n and again == fails
    table = {e["category"]: e for e in attribution.failure_table(fails, rows)}
    assert table["therblig segmentation"]["failures"] == 1 and table["trajectory planning"]["failures"] == 1
    assert table["all failures"]["failures"] == 3 and table["trials"]["failures"] == 4
    assert table["others"]["share_of_failures"] == pytest.approx(1 / 3)
    paths = attribution.write_failures(fails, rows, tmp_path, machine="test box", modes="segments predict")
    with open(paths[0]) as fh:
        assert [r["category"] for r in csv.DictReader(fh)][:5] == list(attribution.CATEGORY_ORDER)
    with open(paths[1]) as fh:
        assert [r["cause"] for r in csv.DictReader(fh)] == ["segmentation", "simulation", "transfer"]
    assert "| therblig segmentation | 1 | 1 | 33.3 % | 0 |" in paths[2].read_text()


def test_without_predicted_modules_nothing_is_re_run_and_the_failed_stage_stands(tmp_path):
    runner = ModuleRunner()
    trials, rows = _evaluate(tmp_path, EvaluationConfig(), runner)
    n = len(runner.calls)
    fails = attribution.attribute_failures(trials, EvaluationConfig(), tmp_path, rows, runner=runner)
    assert len(runner.calls) == n and [f["cause"] for f in fails] == ["simulation", "transfer"]  # seeds 2, 3
    assert fails[0]["tried"] == "" and fails[0]["rescued_by"] == ""


@pytest.mark.skipif(not _registered_allowed(), reason="poses = 'registered' is refused until the harness registers")
def test_where_two_modules_would_each_rescue_the_first_in_pipeline_order_is_named(tmp_path):
    class Both(ModuleRunner):
        def __call__(self, trial, config, folder):  # every trial fails unless one module is true
            row = super().__call__(Trial(trial.task, trial.scenario, 4), config, folder)
            ok = config.segments == "oracle" or config.poses == "oracle"
            row.update(seed=trial.seed, success=ok, simulation="success" if ok else "failed",
                       failed_criteria="" if ok else "object_pose", failed_stage="")
            row.update(attribute(row))
            return row

    cfg = EvaluationConfig(segments="predict", poses="registered")
    runner = Both()
    trials, rows = _evaluate(tmp_path, cfg, runner, seeds=[0])
    (f,) = attribution.attribute_failures(trials, cfg, tmp_path, rows, runner=runner)
    assert f["cause"] == "segmentation" and f["rescued_by"] == "segmentation;registration"


def test_keyframe_boundary_errors_against_the_labels():
    from tbbf_planner.therbligs import Segment, Therblig as T

    truth = [Segment(T.REST, 0, 10), Segment(T.GRASP, 10, 20), Segment(T.USE, 20, 40)]
    assert harness.boundary_errors(truth, truth) == {"seg_boundary_err_mean": 0.0, "seg_boundary_err_max": 0.0}
    late = [Segment(T.REST, 0, 13), Segment(T.GRASP, 13, 18), Segment(T.USE, 18, 40)]
    assert harness.boundary_errors(truth, late) == {"seg_boundary_err_mean": 2.5, "seg_boundary_err_max": 3.0}
    missing = [Segment(T.REST, 0, 20), Segment(T.USE, 20, 40)]  # no R->G nor G->U boundary at all
    assert harness.boundary_errors(truth, missing)["seg_boundary_err_max"] == 40.0


@pytest.mark.skipif(not os.environ.get("TBBF_HEAVY_TESTS"), reason="a real trial and its two re-runs (2-6 min): "
                    "set TBBF_HEAVY_TESTS=1")
def test_a_real_trial_with_a_corrupted_segmentation_is_attributed_to_the_segmentation(tmp_path, monkeypatch):
    """The segmenter is replaced by one that calls the first half of the demonstration Use and the rest Rest:
    the transfer of that problem fails; with the labels instead it plans (this evaluation does not simulate,
    so planning and retiming without a failed stage is its success)."""
    import tbbf_planner.stages as stages
    from tbbf_planner.therbligs import Segment, Therblig as T

    def corrupted(demo, checkpoint=None):
        n = demo.n_frames
        return (Segment(T.USE, 0, n // 2), Segment(T.REST, n // 2, n))

    monkeypatch.setattr(stages, "mgsf_segmenter", corrupted)
    cfg = EvaluationConfig(segments="predict", simulate=False)
    trials, rows = _evaluate(tmp_path, cfg, lambda t, c, f: harness.run_trial(t, c, f), seeds=[5])
    assert rows[0]["failed_stage"] == "transfer" and rows[0]["segment_frame_accuracy"] < 0.5
    (f,) = attribution.attribute_failures(trials, cfg, tmp_path, rows,
                                          runner=lambda t, c, fo: harness.run_trial(t, c, fo))
    assert f["cause"] == "segmentation" and f["category"] == "therblig segmentation"
    assert f["failed_stage"] == "transfer" and f["seg_boundary_err_max"] > 100


def test_a_failure_the_true_bindings_rescue_is_the_context_matchings(tmp_path):
    class Bindings(ModuleRunner):
        def __call__(self, trial, config, folder):  # fails unless the predicted segments get the true objects
            row = super().__call__(Trial(trial.task, trial.scenario, 4), config, folder)
            ok = config.bindings == "oracle"
            row.update(seed=trial.seed, success=ok, simulation="success" if ok else "failed",
                       failed_criteria="" if ok else "object_pose", failed_stage="")
            row.update(attribute(row))
            return row

    cfg = EvaluationConfig(segments="predict")
    runner = Bindings()
    trials, rows = _evaluate(tmp_path, cfg, runner, seeds=[0])
    (f,) = attribution.attribute_failures(trials, cfg, tmp_path, rows, runner=runner)
    assert f["cause"] == "binding" and f["category"] == "context matching" and f["rescued_by"] == "binding"
    assert f["tried"] == "segmentation;binding"
    with pytest.raises(ValidationError) as exc:
        EvaluationConfig(bindings="nearest")
    assert exc.value.field == "--bindings"


def test_predicted_segments_carry_their_wrong_bindings_and_the_oracle_binds_them_true(monkeypatch):
    """The segmenter returns the true therbligs without objects: the binding rule's objects are checked
    against the labels' (a bogus true object adds exactly one wrong binding), and ``bindings = oracle``
    hands the planner the true objects."""
    import dataclasses

    import tbbf_planner.stages as stages
    from tbbf_planner.data.generator import generate_demonstration

    t = Trial("paper_stamping", "sim", 5)
    demo = generate_demonstration(t.task, t.scenario, t.demonstration_seed, index=0)
    monkeypatch.setattr(stages, "mgsf_segmenter",
                        lambda d, checkpoint=None: tuple(dataclasses.replace(s, obj=None) for s in d.segments))
    row = harness._blank_row(t, EvaluationConfig(segments="predict"))
    segs = harness._segments(demo, EvaluationConfig(segments="predict"), row)
    assert all(s.obj is None for s in segs) and row["segment_frame_accuracy"] == 1.0
    assert row["seg_boundary_err_max"] == 0.0
    truth = [s.obj for s in demo.segments]
    assert any(truth) and row["wrong_bindings"] == harness.binding_errors(demo, segs, truth)["wrong_bindings"]
    k = next(i for i, o in enumerate(truth) if o)
    bogus = [("no_such_object" if i == k else o) for i, o in enumerate(truth)]
    assert harness.binding_errors(demo, segs, bogus)["wrong_bindings"] == row["wrong_bindings"] + 1
    oracle = harness._segments(demo, EvaluationConfig(segments="predict", bindings="oracle"), dict(row))
    assert [s.obj for s in oracle] == truth
