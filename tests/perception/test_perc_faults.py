"""The perception benchmark's fault injection, its feature-snapping baselines and one small run."""

import math

import numpy as np
import pytest

from tbbf_planner.perception.faults import keypoints, miscalibrated_camera, offset_grasps, snap_point
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.therbligs import Therblig


def test_large_calibration_fault_is_within_its_range(demo_scene):
    from scipy.spatial.transform import Rotation

    cam = demo_scene.camera
    for seed in range(20):
        bad = miscalibrated_camera(cam, "calib_large", np.random.default_rng(seed))
        shift = np.linalg.norm(bad.X_BC[:3, 3] - cam.X_BC[:3, 3])
        turn = math.degrees(np.linalg.norm(Rotation.from_matrix(bad.X_BC[:3, :3] @ cam.X_BC[:3, :3].T).as_rotvec()))
        assert 0.01 - 1e-9 <= shift <= 0.03 + 1e-9 and 1.0 - 1e-6 <= turn <= 3.0 + 1e-6
        small = miscalibrated_camera(cam, "calib", np.random.default_rng(seed))
        assert np.abs(small.X_BC[:3, 3] - cam.X_BC[:3, 3]).max() <= 0.005 + 1e-9


def test_grasp_fault_moves_grasps_across_the_axis(demo_scene):
    b = demo_scene.object("block")
    ps = [Prompt(0, Therblig.GRASP, 0, (b.x, b.y, 0.04), (math.nan, math.nan), "block"),
          Prompt(1, Therblig.USE, 5, (0.4, 0.0, 0.1), (math.nan, math.nan), "pad")]
    for seed in range(10):
        g, u = offset_grasps(ps, demo_scene, np.random.default_rng(seed))
        d = np.array(g.p_WE[:2]) - [b.x, b.y]
        assert 0.01 - 1e-9 <= np.linalg.norm(d) <= 0.03 + 1e-9
        assert abs(d @ [math.cos(b.yaw), math.sin(b.yaw)]) < 1e-9  # across the major axis
        assert u == ps[1] and g.p_WE[2] == 0.04


def test_snap_point_moves_to_near_keypoints():
    pts = np.array([[100.0, 100.0], [102.0, 100.0], [101.0, 103.0], [300.0, 300.0]])
    assert snap_point(np.array([110.0, 100.0]), pts, k=3) == pytest.approx([101.0, 101.0])
    assert snap_point(np.array([200.0, 200.0]), pts) == pytest.approx([200.0, 200.0])  # none within reach


def test_keypoints_of_every_available_detector(demo_view):
    kps = keypoints(demo_view[0].rgb)
    for name in ("sift", "orb", "fast", "gftt"):
        assert kps[name] is not None and len(kps[name]) > 20, name
    assert len(kps["knn"]) == sum(len(v) for k, v in kps.items() if k != "knn" and v is not None)


def test_benchmark_runs_every_method_and_scores_alignment():
    from tbbf_planner.perception.benchmark import ALIGN_METHODS, METHODS, run_benchmark

    summaries, rows, align = run_benchmark(1, n_demos=1, seed=5_550_000, tasks=["spoon_tilting"],
                                           scenarios=("sim",), faults=("grasp",))
    assert [s["method"] for s in summaries] == list(METHODS)
    assert {r["method"] for r in rows} == set(METHODS) and all(s["scenario"] == "sim+grasp" for s in summaries)
    (a,) = align
    assert a["points"] == 3 and set(ALIGN_METHODS) <= set(a)  # the spoon's Grasp, the bowl's and mug's Use
    # the spoon (3.5 cm wide) grasped 1-3 cm off its axis: part of the 12 mm fingertip disc about the given
    # point is off the spoon whatever the draw; the corrected point loses nothing
    assert a["given"] < 1.0 and a["lapvc"] >= a["given"]


def test_the_benchmark_skips_a_seed_the_generator_cannot_perform(monkeypatch):
    """A seed without a feasible demonstration is skipped for the next one, not the end of the benchmark;
    a generator that can perform none is still an error."""
    import tbbf_planner.data.generator as generator
    from tbbf_planner.data.performer import GenerationError
    from tbbf_planner.perception.benchmark import _demos

    def fake(task, scenario, seed, index=0):
        if seed == 11:
            raise GenerationError("no feasible demonstration", field=f"task {task}")
        return seed

    monkeypatch.setattr(generator, "generate_demonstration", fake)
    assert _demos("plate_scrubbing", "sim", 3, 10) == [10, 12, 13]

    def never(task, scenario, seed, index=0):
        raise GenerationError("no feasible demonstration", field=f"task {task}")

    monkeypatch.setattr(generator, "generate_demonstration", never)
    with pytest.raises(GenerationError):
        _demos("plate_scrubbing", "sim", 1, 10, max_skips=3)
