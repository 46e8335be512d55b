"""``tbbf run DEMO.npz NEW_IMAGE -o OUT/`` and :func:`tbbf_planner.run_from_images`: MGSF segments, bound,
registered, transferred and retimed from images (not simulated here: a stamping simulation takes 30-70 s
on these cores; ``judged_in`` is checked on the hand-off record in tests/perception/test_perc_wiring.py)."""

import dataclasses
import json

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A generated demonstration (with image and depth) and its new layout rendered as an image."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.scene import Scene

    d = tmp_path_factory.mktemp("inputs")
    demo = generate_demonstration("paper_stamping", "sim", 4)
    demo.save(d / "demo.npz")
    true = Scene.from_dict(demo.scene).with_object_pose("stamp", 0.42, 0.28, 0.0).with_object_pose(
        "ink_pad", 0.62, 0.02, 0.4)
    render_new_scene(true, np.random.default_rng(3)).save(d / "new.npz")
    empty = render_new_scene(dataclasses.replace(true, objects=()), np.random.default_rng(3))
    empty.save(d / "empty.npz")
    return d, true


def test_tbbf_run_from_images(inputs, tmp_path):
    from tbbf_planner.cli import main

    d, true = inputs
    out = tmp_path / "out"
    assert main(["run", str(d / "demo.npz"), str(d / "new.npz"), "-o", str(out), "--no-sim", "--no-plots",
                 "-q"]) == 0
    for f in ("segments.json", "bindings.json", "registration.json", "overlay.png", "joint_path.npz",
              "trajectory.npz", "scene_new.json", "scene_true.json", "summary.json", "manifest.json"):
        assert (out / f).is_file(), f
    segs = json.loads((out / "segments.json").read_text())
    assert segs["source"] == "predict" and segs["model"]
    assert json.loads((out / "summary.json").read_text())["verdict"] == "planned"
    new = {o["spec"]["name"]: o for o in json.loads((out / "scene_new.json").read_text())["objects"]}
    for name in ("stamp", "ink_pad"):
        t = true.object(name)
        assert 0.0 < np.hypot(new[name]["x"] - t.x, new[name]["y"] - t.y) < 0.005
    assert json.loads((out / "manifest.json").read_text())["command"] == "run"


def test_an_image_of_an_empty_table_stops_the_run_with_a_named_error(inputs, tmp_path):
    from tbbf_planner import run_from_images

    d, _ = inputs
    with pytest.raises(ValidationError) as exc:
        run_from_images(d / "demo.npz", d / "empty.npz", tmp_path / "out", simulate=False, plots=False)
    assert exc.value.field == "registration" and "not_found" in exc.value.message
    assert exc.value.file == str(d / "empty.npz")
    assert (tmp_path / "out" / "registration.json").is_file()
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["status"] == "error"
