"""The front of the pipeline in steps: segment -> bind -> build, and their artefacts."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import tbbf_planner
from tbbf_planner.errors import ValidationError
from tbbf_planner.stages import SEGMENTS_FORMAT, mgsf_segmenter, prepare_problem
from tbbf_planner.transfer.binding import BINDINGS_FORMAT
from tbbf_planner.transfer.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
BOARD = {"task": "board_rolling", "scenario": "sim", "seed": 0, "index": 0, "duration": 60.0}


def _write(tmp_path, data) -> Path:
    p = tmp_path / "problem.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _has_checkpoint() -> bool:
    from tbbf_planner.segmentation.inference import DEFAULT_CHECKPOINT

    return DEFAULT_CHECKPOINT.exists()


def test_transfer_imports_no_segmenter():
    """The transfer problem and binding modules take a segmenter as an argument; they import none."""
    for name in ("problem.py", "binding.py"):
        tree = ast.parse((ROOT / "tbbf_planner" / "transfer" / name).read_text())
        mods = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        mods |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not any(m.startswith("tbbf_planner.segmentation") for m in mods), name


def test_prepare_writes_the_artefacts_of_a_labelled_problem(tmp_path):
    """``from_demo``: no segmenter runs; the segments are the labels, each bound as its label says, and
    the problem is the one ``transfer.load_problem`` builds."""
    path = PROBLEMS / "paper_stamping_sim_moved.yaml"
    prob = prepare_problem(path, tmp_path)
    ref = load_problem(path)
    assert prob.segments == ref.segments and prob.source == str(path)
    for k in ref.X_WO_new:
        np.testing.assert_array_equal(prob.X_WO_new[k], ref.X_WO_new[k])
    seg = json.loads((tmp_path / "segments.json").read_text())
    assert seg["format"] == SEGMENTS_FORMAT and seg["version"] == 1
    assert seg["source"] == "from_demo" and seg["status"] == "ok" and seg["model"] is None
    assert seg["probabilities"] is None
    assert [(s["therblig"], s["start"], s["stop"]) for s in seg["segments"]] == \
        [(s.therblig.code, s.start, s.stop) for s in prob.segments]
    b = json.loads((tmp_path / "bindings.json").read_text())
    assert b["format"] == BINDINGS_FORMAT and b["version"] == 1
    assert [d["object"] for d in b["bindings"]] == [s.obj for s in prob.segments]
    assert {d["source"] for d in b["bindings"]} == {"labels"}


def test_file_bindings_override_and_are_recorded(tmp_path):
    ref = load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")
    i = next(k for k, s in enumerate(ref.segments) if s.obj is None)
    data = {"demo": {"generate": {"task": "paper_stamping", "scenario": "sim", "seed": 0, "index": 0,
                                  "duration": 60.0}},
            "bindings": {i: "stamp"}, "new_poses": {}}
    prob = prepare_problem(data, tmp_path)
    assert prob.segments[i].obj == "stamp" and prob.source is None
    b = json.loads((tmp_path / "bindings.json").read_text())["bindings"]
    assert b[i] == {"segment": i, "therblig": ref.segments[i].therblig.code, "object": "stamp",
                    "source": "file", "evidence": {}}
    assert all(d["source"] == "labels" for d in b if d["segment"] != i)


def test_predict_without_a_segmenter_is_a_named_error(tmp_path):
    p = _write(tmp_path, {"demo": {"generate": BOARD}, "segments": "predict", "new_poses": {}})
    with pytest.raises(ValidationError, match="tbbf_planner.stages.prepare_problem") as info:
        load_problem(p)
    assert info.value.file == str(p) and info.value.field == "segments"
    assert "tbbf_planner.load_problem" in str(info.value)


def test_predicted_segments_and_rule_bindings_are_saved(tmp_path):
    """``predict``: the segmenter's segments with its model and probabilities, the objects bound by the
    rule with its evidence; the public ``load_problem`` and an injected segmenter give the same problem."""
    if not _has_checkpoint():
        pytest.skip("shipped checkpoint missing")
    p = _write(tmp_path, {"demo": {"generate": BOARD}, "segments": "predict",
                          "new_poses": {"dough_board": [0.5, 0.05, 0.3]}})
    prob = prepare_problem(p, tmp_path / "out")
    seg = json.loads((tmp_path / "out" / "segments.json").read_text())
    assert seg["source"] == "predict" and seg["status"] == "ok" and seg["model"]
    assert seg["checkpoint"].endswith(".pt")
    probs = np.asarray(seg["probabilities"])
    assert probs.shape == (prob.demo.n_frames, len(seg["therbligs"]))
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-3)
    assert [(s["therblig"], s["start"], s["stop"]) for s in seg["segments"]] == \
        [(s.therblig.code, s.start, s.stop) for s in prob.segments]
    b = json.loads((tmp_path / "out" / "bindings.json").read_text())["bindings"]
    assert {d["source"] for d in b} == {"rule"}
    assert [d["object"] for d in b] == [s.obj for s in prob.segments]
    grasps = [d for d in b if d["therblig"] == "G"]
    assert grasps and all(isinstance(d["evidence"]["distance"], float) and "frame" in d["evidence"]
                          for d in grasps)
    assert tbbf_planner.load_problem(p).segments == prob.segments
    assert load_problem(p, segmenter=mgsf_segmenter).segments == prob.segments


def test_failed_segmentation_is_saved_then_raised(tmp_path, monkeypatch):
    import tbbf_planner.segmentation.inference as inference

    monkeypatch.setattr(inference, "segment", lambda demo, model=None: inference.Segmentation(
        inference.SegmentationStatus.FAILED, model="mgsf", message="no features"))
    p = _write(tmp_path, {"demo": {"generate": BOARD}, "segments": "predict", "new_poses": {}})
    with pytest.raises(ValidationError, match="the segmenter failed: no features") as info:
        prepare_problem(p, tmp_path / "out")
    assert info.value.file == str(p) and info.value.field == "segments"
    seg = json.loads((tmp_path / "out" / "segments.json").read_text())
    assert seg["status"] == "failed" and seg["message"] == "no features" and seg["segments"] == []
    assert not (tmp_path / "out" / "bindings.json").exists()
    with pytest.raises(ValidationError, match="the segmenter failed") as info:
        load_problem(p, segmenter=mgsf_segmenter)
    assert info.value.file == str(p)
