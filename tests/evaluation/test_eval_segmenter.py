"""``tbbf evaluate --segmenter`` and the method ``bert`` (TBBF on a BERT-shaped Transformer segmenter trained
here): the option parses, a bad checkpoint is a named error, an output folder keeps its segmenter, and the
BERT-like checkpoint segments a fresh demonstration (no planning, no simulation)."""

from __future__ import annotations

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation import harness
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, plan_trials, run_evaluation
from tbbf_planner.evaluation.segmenters import segmenter_checkpoint


def _parse(*argv):
    from tbbf_planner.cli import build_parser

    return build_parser().parse_args(["evaluate", *argv, "-o", "out"])


def test_the_segmenter_option_parses():
    assert _parse().segmenter == "mgsf"
    assert _parse("--segmenter", "bert").segmenter == "bert"
    args = _parse("--segments", "predict", "--segmenter", "bert")
    cfg = EvaluationConfig(segments=args.segments, segmenter=args.segmenter)
    assert cfg.segmenter == "bert" and cfg.to_dict()["segmenter"] == "bert"


def test_segmenter_names_resolve_to_their_checkpoints(tmp_path):
    from tbbf_planner.baselines import BERT_CHECKPOINT

    assert segmenter_checkpoint("mgsf") is None  # the shipped default
    assert segmenter_checkpoint("bert") == BERT_CHECKPOINT
    assert segmenter_checkpoint("mgsf", "bert") == BERT_CHECKPOINT  # the method fixes its segmenter
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    assert segmenter_checkpoint(str(ckpt)) == ckpt
    assert EvaluationConfig(segmenter=str(ckpt)).segmenter == str(ckpt.resolve())


@pytest.mark.parametrize("bad", ["no/such/model.pt", "", "BERT"])
def test_a_bad_segmenter_is_a_named_error(bad):
    with pytest.raises(ValidationError) as exc:
        EvaluationConfig(segments="predict", segmenter=bad)
    assert exc.value.field == "--segmenter" and "mgsf or bert" in exc.value.expected


def test_the_bert_method_uses_its_own_segmenter(tmp_path):
    from tbbf_planner.baselines import BASELINES, METHODS
    from tbbf_planner.evaluation.cli import _method_modes

    assert "bert" in METHODS and "bert" not in BASELINES and "bert" in harness.method_names()
    assert EvaluationConfig(method="bert").segmenter == "bert"
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    with pytest.raises(ValidationError) as exc:
        EvaluationConfig(method="bert", segmenter=str(ckpt))
    assert exc.value.field == "--segmenter"
    base = EvaluationConfig(segmenter=str(ckpt))  # --methods tbbf,bert --segmenter PATH
    cfg = base.replace(method="bert", **_method_modes("bert"))
    assert (cfg.segments, cfg.segmenter) == ("predict", "bert")
    assert base.replace(method="tbbf", **_method_modes("tbbf")) == base


def test_an_output_folder_keeps_its_segmenter(tmp_path):
    trials = plan_trials(["paper_stamping"], ["sim"], [0])

    def runner(trial, config, folder):
        return {**harness._blank_row(trial, config), "success": True, "verdict": "success"}

    run_evaluation(trials, EvaluationConfig(segments="predict"), tmp_path, runner=runner)
    with pytest.raises(ValidationError) as exc:
        run_evaluation(trials, EvaluationConfig(segments="predict", segmenter="bert"), tmp_path, runner=runner)
    assert exc.value.field == "segmenter"
    assert len(run_evaluation(trials, EvaluationConfig(segments="predict"), tmp_path, runner=runner)) == 1


def test_the_bert_checkpoint_segments_a_fresh_demonstration():
    """The shipped BERT-like checkpoint is the Transformer encoder, and under the method ``bert`` it
    segments a generated demonstration into contiguous therbligs with the accuracy of a trained model
    (a constant or untrained one is near 1/7 - 1/3)."""
    from tbbf_planner.baselines import BERT_CHECKPOINT, bert_segmenter
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.segmentation.train import load_checkpoint

    assert load_checkpoint(BERT_CHECKPOINT).name == "Transformer"
    assert BERT_CHECKPOINT.stat().st_size < 1_000_000
    t = Trial("spoon_tilting", "com", 2)
    demo = generate_demonstration(t.task, t.scenario, t.demonstration_seed, index=0)
    cfg = EvaluationConfig(segments="predict", method="bert")
    row = harness._blank_row(t, cfg)
    segs = harness._segments(demo, cfg, row)
    assert len(segs) == row["n_segments"] >= 5 and segs[0].start == 0 and segs[-1].stop == demo.n_frames
    assert all(a.stop == b.start for a, b in zip(segs, segs[1:]))
    assert 0.7 < row["segment_frame_accuracy"] <= 1.0
    assert [s.therblig for s in bert_segmenter(demo)] == [s.therblig for s in segs]


def test_the_bert_method_needs_a_predicting_problem_file(tmp_path):
    from tbbf_planner.baselines import run_method

    problem = tmp_path / "p.yaml"
    problem.write_text("demo:\n  generate: {task: board_rolling, scenario: com, seed: 0, index: 0, duration: 60.0}\n"
                       "new_poses:\n  dough_board: [0.50, 0.05, 0.3]\n")  # segments: from_demo (the default)
    with pytest.raises(ValidationError) as exc:
        run_method("bert", problem, tmp_path / "run", simulate=False)
    assert exc.value.field == "segments"
