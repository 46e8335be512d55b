"""A round object hidden in part in both images is placed by the rim that is seen, not at the centroid of
what is seen (perception/register._unhidden): spoon tilting com, trial seed 1414, whose mug a water bottle
hides 41 % of in the new image and 19 % of in the demonstration's. At the centroid it lay 13.9 mm off, and
the pour missed its spot (tilt_spot failed 13.6 mm against 10 mm). About 15 s (a demonstration and two
renders)."""

import math

import numpy as np
import pytest

pytest.importorskip("pydrake")


def test_a_mug_hidden_in_both_images_is_placed_by_its_rim(tmp_path):
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.errors import ModelError
    from tbbf_planner.evaluation.harness import plan_trials
    from tbbf_planner.evaluation.registered import register_trial
    from tbbf_planner.evaluation.suite import new_layout_poses

    trial = plan_trials(["spoon_tilting"], ["com"], [1414])[0]
    try:
        demo = generate_demonstration(trial.task, trial.scenario, trial.demonstration_seed, index=0,
                                      config=GeneratorConfig(renderer="drake"))
    except ModelError as exc:  # no EGL here
        pytest.skip(str(exc))
    truth = new_layout_poses(demo, trial.layout_seed_used, layouts="geometric")
    row: dict = {}
    _, perceived, _, _ = register_trial(trial, demo, truth, tmp_path, row, None, geometry="perceived",
                                        renderer="drake")
    err = math.hypot(perceived["mug"][0] - truth["mug"][0], perceived["mug"][1] - truth["mug"][1])
    assert err < 5e-3, (perceived["mug"], truth["mug"], err)
    import json

    reg = json.loads((tmp_path / "registration.json").read_text())
    mug = next(o for o in reg["objects"] if o["name"] == "mug")
    assert "rim" in json.dumps(mug), mug
    assert np.isfinite(err)
