"""Trials with registered poses (``--poses registered``): plan on the perceived scene, judge in the true one.

The end-to-end trial here plans and retimes but does not simulate (``simulate=False``: the simulation of a
stamping trial takes 30-70 s on these cores); that the simulation then uses the true scene is checked on
the hand-off record (tests/perception/test_perc_wiring.py) and in the measurement of the closing note."""

import json

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, run_trial


def test_registered_poses_are_accepted():
    assert EvaluationConfig(poses="registered").poses == "registered"


def test_one_registered_trial_end_to_end(tmp_path, monkeypatch):
    trial = Trial("paper_stamping", "sim", 7)
    row = run_trial(trial, EvaluationConfig(poses="registered", simulate=False), tmp_path)
    assert row["failed_stage"] == "" and row["verdict"] == "planned", row["failure"]
    assert row["reg_status"] == "ok" and row["reg_identity_ok"] is True
    assert 0.0 < row["reg_pos_err_mm_max"] < 5.0 and row["reg_yaw_err_deg_max"] < 3.0
    assert row["reg_objects"].count(":id") == 3
    for f in ("registration.json", "overlay.png", "registration_evidence.json"):
        assert (tmp_path / f).is_file(), f
    # planned on the perceived poses, with the true layout kept for the judge
    true = json.loads((tmp_path / "run" / "scene_true.json").read_text())
    new = json.loads((tmp_path / "run" / "scene_new.json").read_text())
    layout = json.loads((tmp_path / "new_poses.json").read_text())
    for o in true["objects"]:
        assert np.allclose([o["x"], o["y"], o["yaw"]], layout[o["spec"]["name"]], atol=1e-9)
    for o in new["objects"]:
        x, y, _ = layout[o["spec"]["name"]]
        assert 0.0 < np.hypot(o["x"] - x, o["y"] - y) < 0.005
    # the row says which geometry the task objects planned on had: the primitives fitted in the
    # demonstration image ("perceived") or the record's ("recorded")
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.perception.geometry import DEFAULT_GEOMETRY

    assert row["reg_geometry"] == DEFAULT_GEOMETRY
    fitted = {o["name"]: o for o in json.loads((tmp_path / "registration.json").read_text())["objects"]}
    demo = generate_demonstration("paper_stamping", "sim", trial.demonstration_seed, index=0)
    recorded = {o["spec"]["name"]: o["spec"]["size"] for o in demo.scene["objects"]}
    for o in new["objects"]:
        f = fitted[o["spec"]["name"]]
        fp, h = f["demo_pose"]["footprint"], max(f["demo_pose"]["height"], 0.002)
        assert o["spec"]["shape"] == f["shape"] == fp["kind"]
        want = [fp["radius"], h] if fp["kind"] == "cylinder" else [fp["length"], fp["width"], h]
        assert np.allclose(o["spec"]["size"], want, atol=1e-9) == (DEFAULT_GEOMETRY == "perceived")
        assert np.allclose(o["spec"]["size"], recorded[o["spec"]["name"]], atol=1e-9) == (
            DEFAULT_GEOMETRY == "recorded")
    # the simulation stage (run on the saved trajectory, as tbbf simulate does) runs in the true scene and
    # builds its criteria there (the simulator itself replaced: its run takes a minute)
    import importlib

    from tbbf_planner.pipeline import simulate_stage
    from tbbf_planner.scene import Scene
    from tbbf_planner.trajectory import TimedTrajectory

    seen = {}

    def fake(scene, traj, *, criteria=None, **kw):
        seen.update(scene=scene, criteria=criteria)
        raise RuntimeError("stop here")

    monkeypatch.setattr(importlib.import_module("tbbf_planner.sim.simulate"), "simulate", fake)
    with pytest.raises(RuntimeError, match="stop here"):
        simulate_stage(TimedTrajectory.load(tmp_path / "run" / "trajectory.npz"))
    assert seen["scene"] == Scene.from_dict(true) and seen["scene"] != Scene.from_dict(new)
    assert {p.obj for p in seen["criteria"].placements} == {"stamp"} and seen["criteria"].effects


def _empty_table(monkeypatch):
    """Render every new scene without its objects: an image of an empty table."""
    import dataclasses

    import tbbf_planner.perception.scene_image as si

    real = si.render_new_scene

    def empty(scene, rng, **kw):
        return real(dataclasses.replace(scene, objects=()), rng, **kw)

    monkeypatch.setattr(si, "render_new_scene", empty)


def test_a_failed_registration_is_a_failed_registration_trial(tmp_path, monkeypatch):
    _empty_table(monkeypatch)
    row = run_trial(Trial("paper_stamping", "sim", 7), EvaluationConfig(poses="registered"), tmp_path)
    assert row["failed_stage"] == "registration" and not row["success"]
    assert "registration incomplete" in row["failure"] and "stamp not_found" in row["failure"]
    assert row["reg_status"] == "incomplete" and row["reg_identity_ok"] is False
    assert (tmp_path / "registration.json").is_file() and not (tmp_path / "run").exists()


def test_registration_evidence_measures_against_the_truth():
    """A registration compared with a truth moved 1 cm and turned: the errors are the move and the turn
    (modulo the box's half-turn symmetry), and a swapped identity is caught."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.registered import registration_evidence, true_scene_of
    from tbbf_planner.perception.api import register_demonstration
    from tbbf_planner.perception.scene_image import render_new_scene

    demo = generate_demonstration("paper_stamping", "sim", 2)
    layout = {"stamp": [0.40, 0.30, 0.0], "ink_pad": [0.62, 0.05, 0.5], "paper": [0.45, -0.15, 0.2]}
    true = true_scene_of(demo, layout)
    reg = register_demonstration(demo, render_new_scene(true, np.random.default_rng(1)))
    ev = registration_evidence(reg, true, demo)
    assert ev["identity_ok"] and ev["pos_err_mm_max"] < 5.0 and ev["yaw_err_deg_max"] < 3.0
    shifted = true_scene_of(demo, {**layout, "ink_pad": [0.63, 0.05, 0.5 + np.pi + 0.1]})
    ink = next(o for o in registration_evidence(reg, shifted, demo)["objects"] if o["name"] == "ink_pad")
    assert ink["pos_err_mm"] == pytest.approx(10.0, abs=3.0)
    assert ink["yaw_err_deg"] == pytest.approx(np.degrees(0.1), abs=3.0)
    swapped = true_scene_of(demo, {**layout, "stamp": layout["paper"][:2] + [0.0], "paper": [0.40, 0.30, 0.2]})
    ev_s = registration_evidence(reg, swapped, demo)
    assert not ev_s["identity_ok"]


def test_register_trial_refuses_an_ambiguous_or_missing_object(tmp_path, monkeypatch):
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.registered import register_trial

    _empty_table(monkeypatch)
    demo = generate_demonstration("paper_stamping", "sim", 2)
    layout = {"stamp": [0.40, 0.30, 0.0], "ink_pad": [0.62, 0.05, 0.5], "paper": [0.45, -0.15, 0.2]}
    row = {}
    with pytest.raises(ValidationError) as exc:
        register_trial(Trial("paper_stamping", "sim", 1), demo, layout, tmp_path, row)
    assert exc.value.field == "registration" and exc.value.expected
    assert row["reg_status"] != "ok"


def test_predicted_segments_prompt_the_registration(tmp_path, monkeypatch):
    """With predicted segments the registration is prompted by THEIR keyframes, not the labels'."""
    import dataclasses

    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation import registered
    from tbbf_planner.perception import api

    from tbbf_planner.data.generator import GeneratorConfig

    trial = Trial("paper_stamping", "sim", 7)
    demo = generate_demonstration("paper_stamping", "sim", trial.demonstration_seed, index=0,
                                  config=GeneratorConfig(render_image=True))
    # a "prediction": every segment shifted 3 frames later (the first kept at 0, the last at the end)
    shifted = []
    segs = list(demo.segments)
    for i, s in enumerate(segs):
        start = 0 if i == 0 else s.start + 3
        stop = demo.n_frames if i == len(segs) - 1 else s.stop + 3
        shifted.append(dataclasses.replace(s, start=start, stop=stop, obj=None))
    seen = {}

    def fake(d, image, **kw):
        seen["segments"] = [(s.therblig, s.start, s.stop, s.obj) for s in d.segments]
        raise ValidationError("stop here", field="registration")

    monkeypatch.setattr(api, "register_demonstration", fake)
    poses = {o["spec"]["name"]: [o["x"], o["y"], o["yaw"]] for o in demo.scene["objects"]}
    with pytest.raises(ValidationError, match="stop here"):
        registered.register_trial(trial, demo, poses, tmp_path, {}, shifted)
    assert [(t, a, b) for t, a, b, _ in seen["segments"]] == [(s.therblig, s.start, s.stop) for s in shifted]
    labels = [(s.therblig, s.obj) for s in segs]
    assert [(t, o) for t, _, _, o in seen["segments"]] == labels  # bound by the rule to the same objects


def test_a_registered_trial_on_images_of_the_second_renderer(tmp_path):
    """--renderer drake: the demonstration's and the new scene's images come from Drake's RenderEngineVtk,
    which perception was not developed on; the trial still registers every object and plans."""
    pytest.importorskip("pydrake")
    with pytest.raises(ValidationError) as ei:
        EvaluationConfig(renderer="blender")
    assert ei.value.field == "--renderer"
    row = run_trial(Trial("paper_stamping", "sim", 7), EvaluationConfig(poses="registered", simulate=False,
                                                                        renderer="drake"), tmp_path)
    assert row["reg_renderer"] == "drake" and row["reg_status"] == "ok" and row["reg_identity_ok"] is True
    assert row["reg_pos_err_mm_max"] < 5.0 and row["verdict"] == "planned", row["failure"]
