"""Problem files read strictly: every typo, absurd value, ill-typed field or YAML quirk is a named
ValidationError (file, dotted field, what was expected), most of them before anything is generated."""

from pathlib import Path

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.problem import Limits, _generated, load_problem, make_problem

HEAD = "demo:\n  generate: {task: paper_stamping, scenario: sim, seed: 0, index: 0, duration: 60.0}\n"
POSES = "new_poses: {stamp: [0.60, 0.20, 0.25]}\n"


def _write(tmp_path: Path, text: str | bytes) -> Path:
    p = tmp_path / "problem.yaml"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def _gen(**kw) -> str:
    g = {"task": "paper_stamping", "scenario": "sim", "seed": 0, "index": 0, "duration": 60.0}
    g.update(kw)
    return "demo:\n  generate: {" + ", ".join(f"{k}: {v}" for k, v in g.items()) + "}\n" + POSES


# (text of the file, the error's field (exact), a regex its message matches)
CASES = [
    # solver options: unknown, ill-typed, out of range, nested solver options
    (HEAD + POSES + "backend: {name: casadi, options: {max_itr: 5}}\n", "backend.options.max_itr",
     r"unknown casadi back-end option 'max_itr' \(did you mean 'max_iter'\?\).*one of .*max_iter"),
    (HEAD + POSES + "backend: {name: casadi, options: {max_iter: abc}}\n", "backend.options.max_iter", "an integer"),
    (HEAD + POSES + "backend: {name: casadi, options: {max_iter: 2.5}}\n", "backend.options.max_iter", "an integer"),
    (HEAD + POSES + "backend: {name: casadi, options: {max_iter: -3}}\n", "backend.options.max_iter", r"\[0, "),
    (HEAD + POSES + "backend: {name: casadi, options: {tol: 1.0e6}}\n", "backend.options.tol", r"\(0, 1\]"),
    (HEAD + POSES + "backend: {name: casadi, options: {tol: .nan}}\n", "backend.options.tol", "finite"),
    (HEAD + POSES + "backend: {name: casadi, options: {max_cpu_time: '3'}}\n", "backend.options.max_cpu_time",
     "finite number"),
    (HEAD + POSES + "backend: {name: casadi, options: {hessian: bfgs}}\n", "backend.options.hessian",
     "'exact', 'limited-memory'"),
    (HEAD + POSES + "backend: {name: casadi, options: {expand: yes}}\n", "backend.options.expand", "true or false"),
    (HEAD + POSES + "backend: {name: casadi, options: {ipopt: {linear_solver: ma27}}}\n",
     "backend.options.ipopt.linear_solver", "'mumps'"),
    (HEAD + POSES + "backend: {name: casadi, options: {ipopt: {max_itr: 3}}}\n", "backend.options.ipopt.max_itr",
     "unknown IPOPT option 'max_itr'.*acceptable_tol"),
    (HEAD + POSES + "backend: {name: casadi, options: {ipopt: {acceptable_tol: x}}}\n",
     "backend.options.ipopt.acceptable_tol", "finite number"),
    (HEAD + POSES + "backend: {name: casadi, options: {ipopt: 3}}\n", "backend.options.ipopt", "mapping"),
    (HEAD + POSES + "backend: {name: drake, options: {hessian: exact}}\n", "backend.options.hessian",
     "unknown drake back-end option 'hessian'.*two_phase"),
    (HEAD + POSES + "backend: {name: drake, options: {solver: gurobi}}\n", "backend.options.solver", "'snopt'"),
    (HEAD + POSES + "backend: {name: drake, options: {two_phase: no}}\n", "backend.options.two_phase", "true or false"),
    (HEAD + POSES + "backend: {name: drake, options: {snopt: {Major iterations limit: 1.5}}}\n",
     "backend.options.snopt.Major iterations limit", "an integer"),
    (HEAD + POSES + "backend: {name: drake, options: {snopt: {Majr step limit: 2.0}}}\n",
     "backend.options.snopt.Majr step limit", "unknown SNOPT option"),
    (HEAD + POSES + "backend: {name: casadi, options: 0}\n", "backend.options", "mapping"),
    (HEAD + POSES + "backend: {name: casadi, opts: {max_iter: 3}}\n", "backend.opts", "unknown key"),
    (HEAD + POSES + "backend: []\n", "backend", "name, options"),
    # tolerances, limits, knots: sensible ranges and types
    (HEAD + POSES + "tolerances: {keyframe_position: 1.0e6}\n", "tolerances.keyframe_position", r"in \[0.0, 0.05\]"),
    (HEAD + POSES + "tolerances: {path_position: 2}\n", "tolerances.path_position", r"in \[0.0, 0.05\]"),
    (HEAD + POSES + "tolerances: {keyframe_rotation: 3.0}\n", "tolerances.keyframe_rotation", r"in \[0.0, 0.5\]"),
    (HEAD + POSES + "limits: {clearance: 5}\n", "limits.clearance", r"in \[0.0, 0.2\]"),
    (HEAD + POSES + "limits: {retreat_height: 10}\n", "limits.retreat_height", r"in \[0.0, 0.3\]"),
    (HEAD + POSES + "limits: {manipulability_min: 1}\n", "limits.manipulability_min", r"in \[0.0, 0.15\]"),
    (_gen(seed=".nan"), "demo.generate.seed", "finite"),
    (HEAD + POSES + "knots: {stride: 10000}\n", "knots.stride", r"integer in \[1, 100\]"),
    (HEAD + POSES + "knots: {contact_stride: 500}\n", "knots.contact_stride", r"integer in \[1, 100\]"),
    (HEAD + POSES + "limits: [1, 2]\n", "limits", r"got \[1, 2\] \(list\).*a mapping"),
    (HEAD + POSES + "limits: 0\n", "limits", "a mapping"),
    (HEAD + POSES + "tolerances: {keyframe_position: 0.5}\n", "tolerances.keyframe_position", r"in \[0.0, 0.05\]"),
    (HEAD + POSES + "limits: {file: 5}\n", "limits.file", "a path"),
    # the generator spec
    (_gen(seed="abc"), "demo.generate.seed", "an integer >= 0"),
    (_gen(seed=1.7), "demo.generate.seed", "an integer >= 0"),
    (_gen(seed=-1), "demo.generate.seed", "an integer >= 0"),
    (_gen(seed="true"), "demo.generate.seed", "an integer >= 0"),
    (_gen(index=-2), "demo.generate.index", "an integer >= 0"),
    (_gen(duration=".nan"), "demo.generate.duration", "a finite number"),
    (_gen(duration=5), "demo.generate.duration", r"in \[30, 600\].*generator supports"),
    (_gen(duration="1e5"), "demo.generate.duration", "generator supports"),
    (_gen(duration="'60'"), "demo.generate.duration", "generator supports"),
    (_gen(task="nope"), "demo.generate.task", "unknown task 'nope'.*paper_stamping"),
    (_gen(task=7), "demo.generate.task", "unknown task 7"),
    (_gen(scenario="moon"), "demo.generate.scenario", "unknown scenario 'moon'.*sim, com"),
    # new poses
    (HEAD + "new_poses: {stamp: [0.5, 0.1, abc]}\n", "new_poses.stamp[2]", r"\[x m, y m, yaw rad\]"),
    (HEAD + "new_poses: {stamp: {x: 0.5, y: 0.1, yaw: 0.0}}\n", "new_poses.stamp", r"\[x m, y m, yaw rad\]"),
    (HEAD + "new_poses: {stamp: [[0.5], 0.1, 0.2]}\n", "new_poses.stamp[0]", r"\[x m, y m, yaw rad\]"),
    (HEAD + "new_poses: {stamp: [0.5, 0.1, 90]}\n", "new_poses.stamp[2]", "radians, not degrees"),
    (HEAD + "new_poses: {stamp: [1.0e6, 0.1, 0.0]}\n", "new_poses.stamp[0]", r"in \[-3, 3\] m"),
    (HEAD + "new_poses: {stamp: [0.5, .inf, 0.0]}\n", "new_poses.stamp[1]", "finite"),
    (HEAD + "new_poses: {stamp: [true, 0.1, 0.0]}\n", "new_poses.stamp[0]", "finite x"),
    # segments and bindings
    (HEAD + POSES + "segments: [{therblig: R, start: 0, stop: 10.7}]\n", "segments[0].stop", "an integer >= 0"),
    (HEAD + POSES + "segments: [{therblig: R, start: 0.0, stop: 10}]\n", "segments[0].start", "an integer >= 0"),
    (HEAD + POSES + "segments: [{therblig: R, start: .nan, stop: 10}]\n", "segments[0].start", "finite"),
    (HEAD + POSES + "segments: [{therblig: G, start: 0, stop: 10, objet: stamp}]\n", "segments[0].objet",
     "unknown key"),
    (HEAD + POSES + "segments: [{therblig: G, start: 0, stop: 10, object: 3}]\n", "segments[0].object",
     "an object name"),
    (HEAD + POSES + "bindings: {two: stamp}\n", "bindings.two", "an integer segment index"),
    (HEAD + POSES + "bindings: {2.0: stamp}\n", "bindings.2.0", "an integer segment index"),
    (HEAD + POSES + "bindings: {true: stamp}\n", "bindings.True", "an integer segment index"),
    (HEAD + POSES + "bindings: {2: 5}\n", "bindings.2", "an object name or null"),
    (HEAD + POSES + "bindings: 0\n", "bindings", "a mapping segment index -> object"),
]


@pytest.mark.parametrize("text, field, match", CASES)
def test_bad_values_are_named_errors(tmp_path, text, field, match):
    p = _write(tmp_path, text)
    with pytest.raises(ValidationError, match=match) as info:
        load_problem(p)
    assert info.value.file == str(p)
    assert info.value.field == field


@pytest.mark.parametrize("text, match", [
    (HEAD + POSES + POSES, r"duplicate key 'new_poses' at line 4, column 1 \(first at line 3"),
    (HEAD + "new_poses:\n  stamp: [0.6, 0.2, 0.25]\n  paper: [0.66, 0.0, -0.2]\n  stamp: [0.5, 0.1, 0.0]\n",
     r"duplicate key 'stamp' at line 6"),
    ("demo:\n  generate: {task: paper_stamping, seed: 0, seed: 1}\n" + POSES, r"duplicate key 'seed' at line 2"),
    (HEAD + POSES + "knots: {stride: 6\n", r"not valid YAML at line \d+, column \d+"),
    (HEAD + "new_poses:\n  stamp: [0.6, 0.2\n  paper: 1\n", r"not valid YAML at line \d+, column \d+"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"a binary file"),
    (HEAD.encode() + b"# caf\xe9\n" + POSES.encode(), r"not UTF-8 text \(byte 0xe9"),
    ("", "empty"),
    ("# only a comment\n", "empty"),
    ("a: 1\n---\nb: 2\n", r"not valid YAML at line 2, column 1"),
])
def test_unreadable_files_are_named_errors(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(ValidationError, match=match) as info:
        load_problem(p)
    assert info.value.file == str(p)


def test_exponent_floats_read_as_numbers(tmp_path):
    """``1.0e-3`` and ``1e1`` (strings in YAML 1.1) are the numbers written, in settings and options."""
    p = _write(tmp_path, HEAD + POSES + "tolerances: {keyframe_position: 1.0e-3, path_position: 2e-3}\n"
               "backend: {name: casadi, options: {max_cpu_time: 1e1, tol: 1.0E-4}}\n")
    prob = load_problem(p)
    assert prob.tolerances.keyframe_position == 0.001 and prob.tolerances.path_position == 0.002
    assert prob.backend.options == {"max_cpu_time": 10.0, "tol": 1e-4}


def test_joint_margin_over_half_a_joint_range(tmp_path):
    """A margin that leaves a joint no range is an error saying so (file and in code)."""
    p = _write(tmp_path, HEAD + POSES + "limits: {joint_margin: 5}\n")
    with pytest.raises(ValidationError, match="more than half the range of joint 4") as info:
        load_problem(p)
    assert info.value.field == "limits.joint_margin" and info.value.file == str(p)
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    with pytest.raises(ValidationError, match="more than half the range of joint 4") as info:
        make_problem(demo, {}, limits=Limits(joint_margin=1.6))
    assert info.value.field == "limits.joint_margin"
    assert make_problem(demo, {}, limits=Limits(joint_margin=0.2)).limits.joint_margin == 0.2


def test_missing_limits_file_is_named(tmp_path):
    p = _write(tmp_path, HEAD + POSES + "limits: {file: nowhere.yaml}\n")
    with pytest.raises(ValidationError, match="not found") as info:
        load_problem(p)
    assert info.value.field.startswith("limits.file") and info.value.file == str(p)


@pytest.mark.parametrize("kwargs, field, match", [
    ({"options": {"max_itr": 5}}, "backend.options.max_itr", "unknown casadi back-end option"),
    ({"options": {"max_iter": "abc"}}, "backend.options.max_iter", "integer"),
    ({"backend": "drake", "options": {"tol": 1e-3}}, "backend.options.tol", "unknown drake back-end option"),
    ({"bindings": {2.7: "stamp"}}, "bindings", "integers"),
    ({"bindings": {True: "stamp"}}, "bindings", "integers"),
])
def test_make_problem_checks_options_and_bindings(kwargs, field, match):
    demo = _generated("paper_stamping", "sim", 0, 0, 60.0)
    with pytest.raises(ValidationError, match=match) as info:
        make_problem(demo, {}, **kwargs)
    assert info.value.field == field
