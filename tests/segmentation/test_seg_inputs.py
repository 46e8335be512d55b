"""Broken checkpoints are refused by name; non-finite scores never become segments; a recording at another
rate is segmented at the networks' 10 Hz."""

import shutil

import numpy as np
import pytest
import torch
from scipy.interpolate import CubicHermiteSpline

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.demo import DQ, Q, Demonstration
from tbbf_planner.errors import ModelError
from tbbf_planner.segmentation.inference import DEFAULT_CHECKPOINT, SegmentationStatus, segment
from tbbf_planner.segmentation.train import load_checkpoint

pytestmark = pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="shipped checkpoint missing")


@pytest.fixture(scope="module")
def demo():
    return generate_demonstration("paper_stamping", "sim", seed=0, config=GeneratorConfig(render_image=False))


def _corrupted(tmp_path, name, corrupt):
    """A copy of the shipped checkpoint with ``corrupt(payload)`` applied (the shipped file is never written)."""
    path = tmp_path / f"{name}.pt"
    shutil.copyfile(DEFAULT_CHECKPOINT, path)
    ck = torch.load(path, map_location="cpu", weights_only=True)
    corrupt(ck)
    torch.save(ck, path)
    return path


def _set(d, key, value):
    d[key] = value


CORRUPTIONS = {
    "nan_weight": (lambda ck: ck["state_dict"]["head.weight"].view(-1).__setitem__(5, float("nan")),
                   "state_dict.head.weight", "finite"),
    "inf_weight": (lambda ck: ck["state_dict"]["lstm.lstm.weight_ih_l0"].view(-1).__setitem__(0, float("inf")),
                   "state_dict.lstm.lstm.weight_ih_l0", "finite"),
    "zero_std": (lambda ck: ck["normalizer"]["std"].__setitem__(30, 0.0), "normalizer.std[30]", "> 0"),
    "nan_mean": (lambda ck: ck["normalizer"]["mean"].__setitem__(3, float("nan")), "normalizer.mean[3]", "finite"),
    "short_normaliser": (lambda ck: _set(ck["normalizer"], "std", ck["normalizer"]["std"][:26]),
                         "normalizer.std", "40 numbers"),
    "wrong_shape": (lambda ck: _set(ck["state_dict"], "head.weight", torch.zeros(7, 64)),
                    "state_dict.head.weight", "shape (7, 96)"),
    "missing_tensor": (lambda ck: ck["state_dict"].pop("head.bias"), "state_dict.head.bias", "shape (7,)"),
    "extra_tensor": (lambda ck: _set(ck["state_dict"], "head2.weight", torch.zeros(3)), "state_dict.head2.weight",
                     "only the tensors"),
    "other_model": (lambda ck: _set(ck, "model", "TCN"), "state_dict.", "TCN"),
    "bad_grammar": (lambda ck: _set(ck["info"], "grammar", [[1, 0]]), "info.grammar", "(7, 7)"),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_a_broken_checkpoint_is_refused_by_name(tmp_path, demo, name):
    corrupt, field, expected = CORRUPTIONS[name]
    shipped = DEFAULT_CHECKPOINT.read_bytes()
    path = _corrupted(tmp_path, name, corrupt)
    with pytest.raises(ModelError) as exc:
        load_checkpoint(path)
    assert exc.value.file == str(path) and exc.value.field.startswith(field) and expected in exc.value.expected
    res = segment(demo, path)
    assert res.status is SegmentationStatus.FAILED and res.segments == [] and str(path) in res.message
    assert isinstance(res.error, ModelError)
    assert DEFAULT_CHECKPOINT.read_bytes() == shipped


@pytest.mark.filterwarnings("ignore:divide by zero")
def test_non_finite_scores_are_a_named_failure(demo):
    model = load_checkpoint(DEFAULT_CHECKPOINT)
    with torch.no_grad():
        model.net.head.bias.fill_(float("nan"))  # a network broken in memory, past the loader's checks
    res = segment(demo, model)
    assert res.status is SegmentationStatus.FAILED and res.segments == [] and res.probabilities is None
    assert isinstance(res.error, ModelError) and res.error.field == "probabilities" and res.error.frame == 0
    assert "not finite" in res.message
    model = load_checkpoint(DEFAULT_CHECKPOINT)
    model.normalizer.std[:] = 0.0  # x / 0
    res = segment(demo, model)
    assert res.status is SegmentationStatus.FAILED and "not finite" in res.message


def _at_100_hz(d: Demonstration) -> Demonstration:
    """``d`` as a 100-Hz recording of the same motion: joint positions on the cubic Hermite spline through
    the 10-Hz frames (speeds its derivative), every other state linear, labels from the nearest frame."""
    t = np.arange(int(round(d.duration * 100)) + 1) / 100.0 + d.t[0]
    spline = CubicHermiteSpline(d.t, d.q, d.dq, axis=0)
    states = np.stack([np.interp(t, d.t, d.states[:, j]) for j in range(d.states.shape[1])], axis=1)
    states[:, Q], states[:, DQ] = spline(t), spline(t, 1)
    nearest = np.clip(np.rint((t - d.t[0]) * 10.0).astype(int), 0, d.n_frames - 1)
    return Demonstration(states=states, t=t, labels=d.labels[nearest], scene=d.scene, meta={"task": d.task})


def test_a_100_hz_recording_segments_like_its_10_hz_original(tmp_path, demo):
    original = segment(demo)
    assert original.status is SegmentationStatus.OK
    fast = _at_100_hz(demo)
    path = fast.save(tmp_path / "fast.npz")
    loaded = Demonstration.load(path)  # resampled to 10 Hz on load
    assert loaded.n_frames == demo.n_frames
    res = segment(loaded)
    assert res.status is SegmentationStatus.OK
    assert abs(len(res.segments) - len(original.segments)) <= 1, (len(res.segments), len(original.segments))
    # segmented in memory at 100 Hz: at 10 Hz inside, the segments on the recording's own frames
    res = segment(fast)
    assert res.status is SegmentationStatus.OK and res.segments[-1].stop == fast.n_frames
    assert res.probabilities.shape == (fast.n_frames, 7)
    assert abs(len(res.segments) - len(original.segments)) <= 1, (len(res.segments), len(original.segments))
