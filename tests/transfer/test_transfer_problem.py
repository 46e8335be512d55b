"""Problem files: loading, named errors, round trip; make_problem's validation; binding."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.binding import BindingSource, bind_segments
from tbbf_planner.transfer.problem import (KnotConfig, Limits, Tolerances, _generated, load_problem, make_problem,
                                           save_problem)

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
GEN = {"task": "paper_stamping", "scenario": "sim", "seed": 0, "index": 0, "duration": 60.0}


def _write(tmp_path, data) -> Path:
    p = tmp_path / "problem.yaml"
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_example_problems_load():
    files = sorted(PROBLEMS.glob("*.yaml"))
    assert len(files) >= 3
    for f in files:
        prob = load_problem(f)
        assert prob.segments and prob.source == str(f)


@pytest.mark.parametrize("data, field, match", [
    ({"new_poses": {}}, "demo", "exactly one of"),
    ({"demo": {"generate": GEN}, "new_poses": {"nothing": [0, 0, 0]}}, "new_poses.nothing", "unknown object"),
    ({"demo": {"generate": GEN}, "new_poses": {"stamp": [0.5, 0.1]}}, "new_poses.stamp", r"\[x m, y m, yaw rad\]"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "backend": {"name": "gurobi"}}, "backend.name", "casadi"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "limits": {"clearence": 0.1}}, "limits.clearence", "unknown key"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "limits": {"force_max": "many"}}, "limits.force_max", "number"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "knots": {"stride": 0}}, "knots.stride", "integer"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "limits": {"torque_margin": 1.5}}, "limits.torque_margin",
     r"in \[0.0, 0.95\]"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "bindings": {99: "stamp"}}, "bindings.99", "integer"),
    ({"demo": {"generate": GEN}, "new_poses": {}, "whatever": 1}, "whatever", "unknown key"),
    ({"demo": {"file": "missing.npz"}, "new_poses": {}}, "demo.file", "no such file"),
    ({"demo": {"generate": GEN}, "new_poses": {},
      "segments": [{"therblig": "R", "start": 0, "stop": 10}]}, "segments", "segments end"),
])
def test_malformed_problem_files_give_named_errors(tmp_path, data, field, match):
    p = _write(tmp_path, data)
    with pytest.raises(ValidationError, match=match) as info:
        load_problem(p)
    assert info.value.file == str(p)
    assert info.value.field is not None and info.value.field.startswith(field)


def test_not_yaml_names_the_file(tmp_path):
    p = _write(tmp_path, "demo: [unclosed")
    with pytest.raises(ValidationError, match="not valid YAML") as info:
        load_problem(p)
    assert info.value.file == str(p)


def test_save_and_load_round_trip(tmp_path):
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    prob = make_problem(demo, {"stamp": [0.6, 0.2, 0.25]})
    path = save_problem(prob, tmp_path / "p.yaml")
    with pytest.raises(ValidationError, match="overwrite"):
        save_problem(prob, path)
    back = load_problem(path)
    np.testing.assert_allclose(back.X_WO_new["stamp"], prob.X_WO_new["stamp"], atol=1e-6, rtol=0)
    assert back.segments == prob.segments


def test_demo_file_relative_to_the_problem(tmp_path):
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    (tmp_path / "demos").mkdir()
    demo.save(tmp_path / "demos" / "d.npz")
    p = _write(tmp_path, {"demo": {"file": "demos/d.npz"}, "new_poses": {"paper": [0.66, 0.0, -0.2]}})
    prob = load_problem(p)
    assert prob.demo.n_frames == demo.n_frames


@pytest.mark.parametrize("task", ["board_rolling", "foam_block_flipping", "plate_scrubbing", "spoon_tilting",
                                  "paper_stamping", "cup_pouring", "bricks_gluing"])
def test_objects_are_bound_as_the_labels_bind_them(task):
    """The binding rule (nearest footprint at the grasp / use, the support under a release, the next
    contact's object for a transport) gives every segment the object its label names."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.transfer.binding import bind_objects

    d = generate_demonstration(task, "com", 0, index=0, config=GeneratorConfig(render_image=False))
    got = bind_objects([dataclasses.replace(s, obj=None) for s in d.segments], d)
    assert [s.obj for s in got] == [s.obj for s in d.segments]
    assert sum(s.obj is not None for s in got) >= 5


def test_segments_predicted_by_the_default_segmenter(tmp_path):
    """``segments: predict`` runs the shipped segmenter on the demonstration (its labels unused), binds
    the objects and solves; a missing checkpoint is a named error."""
    from tbbf_planner.segmentation.inference import DEFAULT_CHECKPOINT
    from tbbf_planner.stages import load_problem
    from tbbf_planner.transfer import TransferStatus, solve

    if not DEFAULT_CHECKPOINT.exists():
        pytest.skip("shipped checkpoint missing")
    data = {"demo": {"generate": {"task": "board_rolling", "scenario": "sim", "seed": 0, "index": 0,
                                  "duration": 60.0}},
            "segments": "predict", "new_poses": {"dough_board": [0.5, 0.05, 0.3]}}
    prob = load_problem(_write(tmp_path, data))
    labels = make_problem(prob.demo, {}).segments
    codes = [s.therblig.code for s in prob.segments]
    assert codes == [s.therblig.code for s in labels]  # this demonstration is segmented without a miss
    assert [s.obj for s in prob.segments] == [s.obj for s in labels]
    assert all(abs(a.start - b.start) <= 5 for a, b in zip(prob.segments, labels))
    assert solve(prob, diagnose=False).status is TransferStatus.SOLVED
    data["segments"] = {"predict": "nope.pt"}
    with pytest.raises(ValidationError, match="segments.predict"):
        load_problem(_write(tmp_path, data))


@pytest.mark.parametrize("kwargs, field, match", [
    ({"bindings": {99: "stamp"}}, "bindings.99", "integer"),
    ({"bindings": {1: "nothing"}}, "bindings.1", "unknown object"),
    ({"limits": Limits(torque_margin=1.5)}, "limits.torque_margin", r"in \[0.0, 0.95\]"),
    ({"limits": Limits(force_max=float("nan"))}, "limits.force_max", "finite"),
    ({"tolerances": Tolerances(path_position=-1.0)}, "tolerances.path_position", "number"),
    ({"knots": KnotConfig(stride=0)}, "knots.stride", "integer"),
    ({"backend": "gurobi"}, "backend.name", "casadi"),
    ({"segments": "guess"}, "segments", "from_demo"),
])
def test_make_problem_validates_as_load_problem_does(kwargs, field, match):
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    with pytest.raises(ValidationError, match=match) as info:
        make_problem(demo, {}, **kwargs)
    assert info.value.field is not None and info.value.field.startswith(field)


def test_make_problem_needs_objects_on_contact_segments():
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    i = next(k for k, s in enumerate(demo.segments) if s.therblig is Therblig.GRASP)
    with pytest.raises(ValidationError, match="needs an object") as info:
        make_problem(demo, {}, bindings={i: None})
    assert info.value.field == f"bindings.{i}"
    segs = [dataclasses.replace(s, obj=None) for s in demo.segments]
    with pytest.raises(ValidationError, match="needs an object"):
        make_problem(demo, {}, segments=segs)
    with pytest.raises(ValidationError, match="prepare_problem"):
        make_problem(demo, {}, segments="predict")


def test_binding_records_the_rule_and_its_evidence():
    """Unbound segments bound by the rule name their objects as the labels do, each with its evidence."""
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    segs = [dataclasses.replace(s, obj=None) for s in demo.segments]
    b = bind_segments(segs, demo, origin=BindingSource.GIVEN, use_rule=True)
    assert [s.obj for s in b.segments] == [s.obj for s in demo.segments]
    assert all(d.source is BindingSource.RULE and d.evidence["rule"] for d in b.decisions)
    for d in b.decisions:
        if d.therblig is Therblig.GRASP:
            assert d.evidence["distance"] <= d.evidence["runner_up"]["distance"]
    kept = bind_segments(demo.segments, demo, origin=BindingSource.LABELS, overrides={0: "paper"})
    assert kept.decisions[0].source is BindingSource.FILE and kept.segments[0].obj == "paper"
    assert all(d.source is BindingSource.LABELS for d in kept.decisions[1:])
    assert kept.to_dict()["bindings"][1]["source"] == "labels"


def test_a_grasp_while_holding_blames_the_segmentation_and_a_regrasp_takes_the_released_object():
    """Paper stamping's first inking (U on the pad while the stamp is held) read as Release + Grasp: the
    Grasp right after the Release takes the stamp again; read as a Grasp alone, a named error."""
    from tbbf_planner.errors import ValidationError

    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    segs = [dataclasses.replace(s, obj=None) for s in demo.segments]
    i = next(k for k, s in enumerate(demo.segments) if s.therblig is Therblig.USE)
    assert demo.segments[i].obj == "ink_pad"
    u = segs[i]
    mid = (u.start + u.stop) // 2
    regrasp = [*segs[:i], dataclasses.replace(u, therblig=Therblig.RELEASE, stop=mid),
               dataclasses.replace(u, therblig=Therblig.GRASP, start=mid), *segs[i + 1:]]
    b = bind_segments(regrasp, demo, origin=BindingSource.GIVEN, use_rule=True)
    assert b.segments[i].obj == "ink_pad"  # set down on the pad
    assert b.segments[i + 1].obj == "stamp" and "re-grasp" in b.decisions[i + 1].evidence["rule"]
    assert [s.obj for s in b.segments[i + 2:]] == [s.obj for s in demo.segments[i + 1:]]
    grasp = [*segs[:i], dataclasses.replace(u, therblig=Therblig.GRASP), *segs[i + 1:]]
    with pytest.raises(ValidationError) as ei:
        bind_segments(grasp, demo, origin=BindingSource.GIVEN, use_rule=True)
    assert ei.value.field == f"segments[{i}]" and "'stamp'" in ei.value.message
    assert "segmentation" in ei.value.message
