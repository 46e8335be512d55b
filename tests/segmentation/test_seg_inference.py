"""The shipped checkpoint segments generated demonstrations; the CLI verbs; light imports."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.segmentation.inference import DEFAULT_CHECKPOINT, SegmentationStatus, segment
from tbbf_planner.therbligs import validate_segments

TRAINING_TASK_ACCURACY = 85.0  # % frame accuracy, lower bound for one demonstration of a training task
NOVEL_TASK_ACCURACY = 75.0  # % for one demonstration of a novel task (measured ~90 %+, see the model card)

pytestmark = pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="shipped checkpoint missing")


@pytest.fixture(scope="module")
def demos():
    cfg = GeneratorConfig(render_image=False)
    return {"cup_pouring": generate_demonstration("cup_pouring", "com", seed=123, config=cfg),
            "plate_scrubbing": generate_demonstration("plate_scrubbing", "com", seed=123, config=cfg)}


def test_shipped_checkpoint_segments_demonstrations(demos):
    for task, bound in (("cup_pouring", TRAINING_TASK_ACCURACY), ("plate_scrubbing", NOVEL_TASK_ACCURACY)):
        d = demos[task]
        res = segment(d)
        assert res.status is SegmentationStatus.OK and res.model == "MGSF+TCN"
        assert res.probabilities.shape == (d.n_frames, 7)
        np.testing.assert_allclose(res.probabilities.sum(1), 1.0, atol=1e-6)
        validate_segments(res.segments, d.n_frames)
        assert min(s.length for s in res.segments) >= 3  # no flicker
        acc = 100 * float((res.labels == d.labels).mean())
        assert acc > bound, (task, acc)


def test_failure_is_a_status_not_an_exception(demos, tmp_path):
    res = segment(demos["cup_pouring"], tmp_path / "missing.pt")
    assert res.status is SegmentationStatus.FAILED and "missing.pt" in res.message


def test_cli_predict_writes_json_and_plot(demos, tmp_path):
    from tbbf_planner.cli import main

    demo_path = demos["cup_pouring"].save(tmp_path / "cup.npz")
    out = tmp_path / "segs.json"
    png = tmp_path / "segs.png"
    assert main(["segment", "predict", str(demo_path), "-o", str(out), "--plot", str(png)]) == 0
    data = json.loads(out.read_text())
    assert data["status"] == "ok" and data["segments"][0]["start"] == 0
    assert data["segments"][-1]["stop"] == 600 and len(data["probabilities"]) == 600
    assert png.stat().st_size > 5000
    assert main(["segment", "predict", str(tmp_path / "nope.npz"), "-o", str(out)]) == 2


def test_cli_module_imports_nothing_heavy():
    code = ("import sys, tbbf_planner.segmentation.cli, tbbf_planner.segmentation; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
