"""The task-effect criteria compare an effect in the best of the acted-on object's equivalent frames: a
shape that looks the same turned (a round plate, a box by a half turn) has no observable heading, and the
planner is free to use any of them. A turn the shape does not allow still fails."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tbbf_planner.sim.criteria import PlacedPose
from tbbf_planner.sim.effects import Raster, _best_cover, _best_spot, _placement_results, symmetry_turns


def _disc_points(r=0.12, n=64):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[r * np.cos(a), r * np.sin(a), np.full(n, 0.02)]


def _cells_in(raster, centre, radius):
    d = np.linalg.norm(raster.centres - np.asarray(centre), axis=1)
    return np.flatnonzero(raster.footprint & (d <= radius))


def _turn(p, a):
    c, s = math.cos(a), math.sin(a)
    return np.asarray(p) @ np.array([[c, s], [-s, c]])


def test_symmetry_turns():
    assert symmetry_turns(2 * math.pi).tolist() == [0.0]
    assert np.allclose(symmetry_turns(math.pi), [0.0, math.pi])
    assert np.allclose(symmetry_turns(math.pi / 2), [0, math.pi / 2, math.pi, 1.5 * math.pi])
    assert len(symmetry_turns(0.0)) == 180


@pytest.mark.parametrize("turn_deg", [56.0, 180.0])
def test_a_scrub_turned_about_a_round_plate_covers_the_demonstrated_area(turn_deg):
    raster = Raster(_disc_points())
    want = _cells_in(raster, (-0.035, 0.004), 0.03)
    got = _cells_in(raster, _turn(np.array([-0.035, 0.004]), math.radians(turn_deg)), 0.03)
    frac_round, turn = _best_cover(raster, raster.centres[want], got, 0.0)
    assert frac_round >= 0.9
    assert abs(math.degrees(turn) - turn_deg) <= 4.0
    # the same cells judged as if the plate had no symmetry: the scrub is elsewhere
    assert _best_cover(raster, raster.centres[want], got, 2 * math.pi)[0] < 0.5


def test_a_box_allows_its_half_turn_only():
    box = np.array([[x, y, 0.01] for x in (-0.1, 0.1) for y in (-0.06, 0.06)])
    raster = Raster(box)
    want = _cells_in(raster, (0.05, 0.02), 0.025)
    half = _cells_in(raster, (-0.05, -0.02), 0.025)
    quarter = _cells_in(raster, _turn(np.array([0.05, 0.02]), math.pi / 2), 0.025)
    assert _best_cover(raster, raster.centres[want], half, math.pi)[0] >= 0.95
    assert _best_cover(raster, raster.centres[want], quarter, math.pi)[0] < 0.3
    assert _best_cover(raster, raster.centres[want], half, 2 * math.pi)[0] < 0.3


def test_spot_distance_modulo_symmetry():
    spot = np.array([0.03, 0.0])
    p = _turn(spot, 1.0)
    assert _best_spot(p, spot, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert _best_spot(p, spot, 2 * math.pi) == pytest.approx(np.linalg.norm(p - spot))
    assert _best_spot(-spot, spot, math.pi) == pytest.approx(0.0, abs=1e-12)
    assert _best_spot(np.array([0.045, 0.0]), spot, 0.0) == pytest.approx(0.015)  # off radius: no turn helps


def _pose(x, y, yaw=0.0):
    X = np.eye(4)
    X[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    X[:2, 3] = (x, y)
    return X


def test_a_placement_on_a_box_support_is_judged_in_its_turned_frame():
    X_SO = _pose(0.04, 0.0)  # demonstrated: 4 cm off the pad's centre along its x axis
    pad = _pose(0.5, 0.1)
    log = SimpleNamespace(object_poses={"pad": np.stack([pad, pad]),
                                        "block": np.stack([_pose(0.3, 0.0), pad @ _pose(-0.04, 0.0, math.pi)])})
    turned_ok = PlacedPose("block", "pad", X_SO, symmetry="box", support_symmetry=math.pi)
    pos, ang = _placement_results(turned_ok, log)
    assert pos.passed and pos.value < 1e-9 and ang.passed
    no_sym = PlacedPose("block", "pad", X_SO, symmetry="box")
    assert not _placement_results(no_sym, log)[0].passed  # 8 cm off in the pad's own frame


def test_cover_is_judged_by_cell_positions_when_the_demonstrated_grid_differs():
    """A demonstration measured on a plate 1 mm smaller than the true one (a perceived plate) has one cell
    fewer per row: its cells, read as flat indices into the true plate's grid, would point elsewhere."""
    from tbbf_planner.sim.effects import demo_cell_centres

    def disc(r):
        a = np.linspace(0, 2 * math.pi, 64, endpoint=False)
        return np.c_[r * np.cos(a), r * np.sin(a), np.full(a.size, 0.02)]

    seen, true = Raster(disc(0.1345)), Raster(disc(0.1355))
    assert seen.shape != true.shape
    want = _cells_in(seen, (-0.035, 0.004), 0.03)
    d = seen.to_dict(want)
    got = _cells_in(true, (-0.035, 0.004), 0.03)
    assert _best_cover(true, demo_cell_centres(d), got, 2 * math.pi)[0] >= 0.97
    # the same scrub 6 cm away covers little of it: the criterion still fails a miss
    miss = _cells_in(true, (0.035, 0.004), 0.03)
    assert _best_cover(true, demo_cell_centres(d), miss, 2 * math.pi)[0] < 0.2
    # what the flat indices would have said
    wrong = true.centres[np.asarray(d["cells"])]
    assert _best_cover(true, wrong, got, 2 * math.pi)[0] < 0.9
