"""Data split, determinism for a seed, and a tiny training run that demonstrably learns."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.robot import PandaKinematics
from tbbf_planner.segmentation.data import FEATURE_NAMES, SplitDataset, features, item_from_demo, load_folder
from tbbf_planner.segmentation.evaluate import evaluate_model
from tbbf_planner.segmentation.train import TrainConfig, load_checkpoint, save_checkpoint, train_model

TASKS = ("tool_pick_and_place", "cup_pouring", "surface_wiping")
PER_TASK = 5


@pytest.fixture(scope="module")
def demos():
    kin = PandaKinematics()
    cfg = GeneratorConfig(render_image=False)
    return [generate_demonstration(t, "sim", seed=11, index=i, config=cfg, kin=kin)
            for t in TASKS for i in range(PER_TASK)]


@pytest.fixture(scope="module")
def items(demos):
    return [item_from_demo(d, f"{d.task}_{i}") for i, d in enumerate(demos)]


def test_features_contract(demos):
    x = features(demos[0].states)
    assert x.shape == (600, len(FEATURE_NAMES)) and x.dtype == np.float32
    np.testing.assert_array_equal(x[:, :26], demos[0].states.astype(np.float32))  # raw features come first


def test_split_by_demonstration_is_stratified_and_seeded(items):
    a = SplitDataset.from_items(items, seed=3)
    b = SplitDataset.from_items(items, seed=3)
    names = lambda xs: [it.name for it in xs]  # noqa: E731
    assert names(a.train) == names(b.train) and names(a.test) == names(b.test)
    assert not set(names(a.train)) & set(names(a.val)) | set(names(a.test)) & set(names(a.train))
    assert len(a.train) + len(a.val) + len(a.test) == len(items)
    for t in TASKS:  # every task in every split
        for split in (a.train, a.val, a.test):
            assert any(it.task == t for it in split)
    allx = np.concatenate([it.x for it in a.train])
    np.testing.assert_allclose(a.normalizer.mean, allx.mean(0), rtol=1e-4, atol=1e-4)
    c = SplitDataset.from_items(items, seed=4)
    assert names(c.test) != names(a.test)


def test_load_folder_and_errors(demos, tmp_path):
    from tbbf_planner.errors import ValidationError

    for i, d in enumerate(demos[:2]):
        d.save(tmp_path / f"d{i}.npz")
    assert len(load_folder(tmp_path)) == 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValidationError, match="no .npz"):
        load_folder(tmp_path / "empty")
    with pytest.raises(ValidationError, match="not a folder"):
        load_folder(tmp_path / "missing")


@pytest.mark.parametrize("name", ["MGSF", "TCN"])
def test_deterministic_for_a_seed(items, name):
    data = SplitDataset.from_items(items, seed=0)
    cfg = TrainConfig(max_epochs=2, patience=5)
    r1 = train_model(data, name, 5, cfg)
    r2 = train_model(data, name, 5, cfg)
    for k, v in r1.model.net.state_dict().items():
        assert torch.equal(v, r2.model.net.state_dict()[k]), k
    assert [h["val_loss"] for h in r1.history] == [h["val_loss"] for h in r2.history]


def test_tiny_training_learns(items, tmp_path):
    data = SplitDataset.from_items(items, seed=0)
    res = train_model(data, "MGSF", 0, TrainConfig(max_epochs=14, patience=14, lr=5e-3))
    losses = [h["train_loss"] for h in res.history]
    assert losses[-1] < 0.5 * losses[0]
    scores = evaluate_model(res.model, data.test)
    y = np.concatenate([it.y for it in data.test])
    majority = 100 * np.bincount(y).max() / y.size
    assert scores.recall_w > max(100 / 7, majority) + 15, (scores.recall_w, majority)
    # the checkpoint round-trips to the same predictions
    path = save_checkpoint(res.model, tmp_path / "m.pt")
    again = load_checkpoint(path)
    np.testing.assert_allclose(again.predict_proba(data.test[0].x), res.model.predict_proba(data.test[0].x),
                               atol=1e-6, rtol=0)


def test_cli_train_writes_a_loadable_checkpoint(demos, tmp_path):
    from tbbf_planner.cli import main

    folder = tmp_path / "data"
    for i, d in enumerate(demos):
        d.save(folder / f"{d.task}_{i:03d}.npz")
    out = tmp_path / "ck.pt"
    assert main(["segment", "train", "--data", str(folder), "--model", "TCN", "--seed", "1", "--out", str(out),
                 "--epochs", "1"]) == 0
    m = load_checkpoint(out)
    assert m.name == "TCN" and "test_metrics" in m.info
    assert m.feature_set == "invariant"  # the default inputs of every model: no absolute joint angles / TCP pose
    assert main(["segment", "train", "--data", str(folder), "--model", "TCN", "--seed", "1", "--out", str(out),
                 "--epochs", "1", "--feature-set", "all"]) == 0
    assert load_checkpoint(out).feature_set == "all"
    assert main(["segment", "train", "--data", str(folder), "--model", "TCN", "--out", str(out),
                 "--feature-set", "nope"]) == 2
    assert main(["segment", "train", "--data", str(folder), "--model", "Nope", "--out", str(out)]) == 2
