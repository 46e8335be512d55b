"""Layouts checked for physical sense (tbbf_planner.scene.Scene.layout_problems / check_layout): real
footprints on the table top, no two overlapping except where the task rests one object on another."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.data.layouts import sample_layout
from tbbf_planner.data.supports import task_supports
from tbbf_planner.data.tasks import TASKS, task_objects
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import LAYOUT_TOLERANCE, ObjectSpec, Part, Scene, SceneObject

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
BOX = ObjectSpec("box", "box", (0.20, 0.10, 0.05), 0.2)
SLAB = ObjectSpec("slab", "box", (0.30, 0.02, 0.03), 0.2)
DISC = ObjectSpec("disc", "cylinder", (0.05, 0.05), 0.1)
PAPER = ObjectSpec("paper", "box", (0.21, 0.15, 0.002), 0.005)
MUG = ObjectSpec("mug", "composite", (), 0.3, parts=(
    Part("cylinder", (0.04, 0.09)),
    Part("box", (0.03, 0.012, 0.05), xyz=(0.05, 0.0, 0.02)),  # the handle, 2 cm above the table
))


def _scene(*placed: tuple[ObjectSpec, float, float, float]) -> Scene:
    named = []
    for i, (spec, x, y, yaw) in enumerate(placed):
        if any(o.name == spec.name for o in named):
            spec = ObjectSpec(f"{spec.name}_{i}", spec.shape, spec.size, spec.mass, parts=spec.parts)
        named.append(SceneObject(spec, x, y, yaw))
    return Scene(objects=tuple(named))


def _kinds(scene: Scene, **kw) -> list[tuple[str, tuple[str, ...]]]:
    return [(p.kind, p.objects) for p in scene.layout_problems(**kw)]


def _paper_stamping_scene() -> Scene:
    return sample_layout(task_objects(TASKS["paper_stamping"]), "sim", np.random.default_rng(0))


def test_an_object_past_the_table_edge_is_found() -> None:
    scene = _paper_stamping_scene()
    x_max = scene.table.bounds_xy[1]
    off = scene.with_object_pose("stamp", x_max - 0.025 + 0.06, 0.0, 0.0)  # the stamp 6 cm past the edge
    [p] = off.layout_problems()
    assert p.kind == "off_table" and p.objects == ("stamp",) and p.depth == pytest.approx(0.06)
    with pytest.raises(ValidationError) as exc:
        off.check_layout(file="new.yaml")
    assert exc.value.file == "new.yaml" and exc.value.field == f"objects[{off.object_names.index('stamp')}]"
    assert "table" in exc.value.message and "x in" in exc.value.expected
    assert scene.with_object_pose("stamp", x_max - 0.025, 0.0, 0.0).layout_problems() == []  # at the edge: fine


def test_a_box_footprint_is_its_rotated_corners_not_a_circle() -> None:
    y_max = 0.7
    half_diag = math.hypot(0.10, 0.05)
    corner_out = _scene((BOX, 0.5, y_max - 0.05 + 0.004, math.pi / 2 + 0.0))  # turned: 10 cm half-extent in y
    assert _kinds(corner_out) == [("off_table", ("box",))]
    assert _kinds(_scene((BOX, 0.5, y_max - 0.05, 0.0))) == []  # its long side along x: it fits
    diag = math.pi / 2 - math.atan2(0.05, 0.10)  # a corner points along +y
    assert _kinds(_scene((BOX, 0.5, y_max - half_diag + 0.003, diag))) == [("off_table", ("box",))]
    # two long slabs side by side 1 cm apart: their bounding circles overlap, the slabs do not
    parallel = _scene((SLAB, 0.5, 0.0, 0.0), (SLAB, 0.5, 0.03, 0.0))
    assert parallel.overlapping_pairs() and parallel.layout_problems() == []
    crossed = _scene((SLAB, 0.5, 0.0, 0.0), (SLAB, 0.5, 0.03, math.pi / 2))
    assert _kinds(crossed) == [("overlap", ("slab", "slab_1"))]


@pytest.mark.parametrize("gap, found", [(0.0, False), (0.02, False), (-0.5 * LAYOUT_TOLERANCE, False),
                                        (-0.003, True), (-0.05, True)])
def test_touching_is_fine_overlapping_is_not(gap: float, found: bool) -> None:
    side = _scene((BOX, 0.5, 0.0, 0.0), (BOX, 0.7 + gap, 0.0, 0.0))
    turned = _scene((BOX, 0.5, 0.0, 0.0), (BOX, 0.65 + gap, 0.0, math.pi / 2))
    d = 0.05 / math.sqrt(2) + gap / math.sqrt(2)  # a disc at the box's corner, along its diagonal
    corner = _scene((BOX, 0.5, 0.0, 0.0), (DISC, 0.6 + d, 0.05 + d, 0.0))
    discs = _scene((DISC, 0.5, 0.0, 0.0), (DISC, 0.6 + gap, 0.0, 0.0))
    for scene in (side, turned, corner, discs):
        problems = scene.layout_problems()
        assert bool(problems) == found, (scene.object_names, gap, problems)
        if found:
            assert problems[0].kind == "overlap" and problems[0].depth == pytest.approx(-gap, abs=1e-6)


def test_a_composite_is_the_union_of_its_parts_at_their_heights() -> None:
    # the mug's handle reaches 6.5 cm from its axis, 2 cm above the table: over a sheet of paper it is fine,
    # against a box it is not
    assert _kinds(_scene((MUG, 0.5, 0.0, 0.0), (PAPER, 0.5 + 0.04 + 0.105, 0.0, 0.0))) == []
    assert _kinds(_scene((MUG, 0.5, 0.0, 0.0), (BOX, 0.5 + 0.06 + 0.1, 0.0, 0.0))) == [("overlap", ("mug", "box"))]
    assert _kinds(_scene((MUG, 0.5, 0.0, 0.0), (BOX, 0.5 + 0.065 + 0.1, 0.0, 0.0))) == []


def test_the_stamp_on_the_ink_pad_and_the_pad_on_the_paper_are_found() -> None:
    scene = _paper_stamping_scene()
    pad, paper = scene.object("ink_pad"), scene.object("paper")
    on_pad = scene.with_object_pose("stamp", pad.x + 0.01, pad.y, 0.0)
    assert _kinds(on_pad) == [("overlap", ("stamp", "ink_pad"))]
    pad_on_paper = scene.with_object_pose("ink_pad", paper.x, paper.y, paper.yaw + 0.3)
    assert _kinds(pad_on_paper) == [("overlap", ("ink_pad", "paper"))]
    with pytest.raises(ValidationError, match="'stamp' and 'ink_pad' overlap"):
        on_pad.check_layout(task_supports("paper_stamping"))


def test_only_the_support_the_task_declares_is_allowed() -> None:
    assert task_supports("bricks_gluing") == {("brick_a", "brick_b")}
    assert task_supports("tool_pick_and_place") == {("screwdriver", "tool_tray"), ("pliers", "tool_tray")}
    assert task_supports("paper_stamping") == frozenset()  # the stamp goes back where it was picked
    d = generate_demonstration("bricks_gluing", "sim", 0, config=GeneratorConfig(render_image=False))
    scene = Scene.from_dict(d.scene)
    X = np.asarray(d.meta["final_poses"]["brick_a"])  # brick A pressed onto brick B
    glued = scene.with_object_pose("brick_a", X[0, 3], X[1, 3], math.atan2(X[1, 0], X[0, 0]))
    assert _kinds(glued) == [("overlap", ("brick_a", "brick_b"))]
    supports = task_supports("bricks_gluing")
    assert glued.layout_problems(supports) == [] and glued.check_layout(supports) is glued
    b = scene.object("brick_b")
    glue_on_b = glued.with_object_pose("glue", b.x, b.y, 0.0)
    assert _kinds(glue_on_b, supports=supports) == [("overlap", ("glue", "brick_a")), ("overlap", ("glue", "brick_b"))]


@pytest.mark.parametrize("task", list(TASKS))
def test_sampled_layouts_have_no_problems(task: str) -> None:
    made = 0
    for scenario in ("sim", "com"):
        for seed in range(6):
            try:
                scene = sample_layout(task_objects(TASKS[task]), scenario, np.random.default_rng(seed))
            except ValidationError:  # no layout found for this seed: nothing to check
                continue
            made += 1
            assert scene.layout_problems() == [], (scenario, seed)
    assert made >= 10


def test_bundled_problems_new_scenes_have_no_problems() -> None:
    from tbbf_planner.transfer.problem import load_problem

    files = sorted(PROBLEMS.glob("*.yaml")) + sorted((PROBLEMS / "novel").glob("*.yaml"))
    assert len(files) >= 16
    for f in files:
        problem = load_problem(f)
        demo_scene = Scene.from_dict(problem.demo.scene)
        assert demo_scene.layout_problems() == [], f.name
        new = demo_scene  # the demonstration's scene with the objects moved (pipeline.new_scene_of)
        for name, X in problem.X_WO_new.items():
            new = new.with_object_pose(name, float(X[0, 3]), float(X[1, 3]), math.atan2(X[1, 0], X[0, 0]))
        found = new.layout_problems()
        if f.name == "paper_stamping_sim_unreachable.yaml":  # its stamp lies 1.3 m out, past the table's end
            assert all(p.kind == "off_table" and p.objects == ("stamp",) for p in found)
        else:
            assert found == [], (f.name, found)
