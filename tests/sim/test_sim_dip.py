"""The dip's scoop point (``effects.scoop_point``): a point fixed in the tool's own frame, found on the
demonstration and then carried by the run's pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import ObjectSpec
from tbbf_planner.sim.criteria import UseEffect
from tbbf_planner.sim.effects import patch_centre, scoop_point

SPOON = ObjectSpec("spoon", "box", (0.16, 0.035, 0.02), 0.05).hull_points_O()


def _rolled(roll_deg: float, pitch_deg: float, xyz=(0.0, 0.0, 0.08)) -> np.ndarray:
    """The spoon's pose rolled about its long axis (x) by ``roll_deg``, then pitched about y."""
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    X = np.eye(4)
    X[:3, :3] = Ry @ Rx
    X[:3, 3] = xyz
    return X


@pytest.mark.parametrize("pitch", [-2.0, -0.5, 0.0, 0.5, 2.0])
def test_a_rolled_spoons_scoop_point_is_where_its_lower_edge_crosses_the_bowls_axis(pitch):
    """A spoon rolled 27 deg onto the long edge of its lower face, its middle over the bowl: whichever
    end a slight pitch puts lowest, the scoop point is on that edge, over the bowl's axis (the lowest
    corner, the old contact patch, is 8 cm away at the edge's end)."""
    X_WO = np.eye(4)
    X_WO[:2, 3] = [0.0, 0.0175 * math.cos(math.radians(27.0))]  # under the lower edge's middle
    X_WT = _rolled(-27.0, pitch)
    p_T = scoop_point(SPOON, X_WT, X_WO)
    assert p_T[2] == pytest.approx(0.0) and p_T[1] == pytest.approx(0.0175)  # on the lowest edge
    p_W = X_WT[:3, :3] @ p_T + X_WT[:3, 3]
    assert np.linalg.norm(p_W[:2] - X_WO[:2, 3]) < 2e-3
    if abs(pitch) >= 2.0:
        assert np.linalg.norm(patch_centre(SPOON, X_WT)[0][:2] - X_WO[:2, 3]) > 0.07


def test_the_scoop_point_stays_on_the_edge_when_the_axis_is_beyond_its_end():
    X_WO = np.eye(4)
    X_WO[:2, 3] = [0.2, 0.0]
    p_T = scoop_point(SPOON, _rolled(-27.0, 1.0), X_WO)
    assert p_T.tolist() == pytest.approx([0.08, 0.0175, 0.0])


def _dip(demo):
    return UseEffect("dip", "sugar_bowl", "spoon", 0.0, 1.0, demo, SPOON, SPOON, 0, opening=0.05)


def test_a_dip_without_its_scoop_point_is_a_named_error():
    with pytest.raises(ValidationError, match="point_T"):
        _dip({"spot_O": [0.0, 0.0]})
    with pytest.raises(ValidationError, match="point_T"):
        _dip({"spot_O": [0.0, 0.0], "point_T": [0.0, float("nan"), 0.0]})
    assert _dip({"spot_O": [0.0, 0.0], "point_T": [0.08, 0.0175, 0.0]}).kind == "dip"


@pytest.mark.parametrize("tool_symmetry, passes", [(math.pi, True), (2 * math.pi, False)])
def test_a_box_spoon_held_half_a_turn_round_scoops_with_its_other_end(tool_symmetry, passes):
    """A box spoon (yaw symmetry pi) grasped turned half a turn about its z axis dips the same: its scoop
    point is taken in its best equivalent frame; a tool without that symmetry is judged at the point
    itself, 16 cm away."""
    from tbbf_planner.sim.effects import _scoop_spot

    X_WO = np.eye(4)
    X_WT = _rolled(-27.0, 2.0, xyz=(-0.08, 0.0, 0.08))  # its +x end over the bowl's axis
    p_T = scoop_point(SPOON, X_WT, X_WO)
    spot = (X_WT[:3, :3] @ p_T + X_WT[:3, 3])[:2]
    turned = X_WT.copy()
    turned[:3, :2] *= -1.0  # the same pose turned half a turn about its own z axis
    e = UseEffect("dip", "sugar_bowl", "spoon", 0.0, 1.0, {"spot_O": spot.tolist(), "point_T": p_T.tolist()},
                  SPOON, SPOON, 0, opening=0.05, tool_symmetry=tool_symmetry)
    p, turn = _scoop_spot(e, turned, X_WO, spot)
    assert bool(np.linalg.norm(p - spot) < 1e-9) is passes
    assert turn == pytest.approx(math.pi if passes else 0.0)


def _dip_log(body: str, force: float = 5.0):
    """A 1-s log of the spoon dipping at its demonstrated spot, ``body`` making the strongest contact with
    the sugar bowl (``force`` N) over its middle 0.4 s."""
    from tbbf_planner.sim.report import SimLog

    t = np.arange(0.0, 1.0, 0.01)
    n = t.size
    X_WT = _rolled(-27.0, 2.0, xyz=(-0.08, 0.0, 0.08))
    f = np.where((t > 0.3) & (t < 0.7), force, 0.0)
    z = np.zeros((n, 7))
    poses = {"spoon": np.repeat(X_WT[None], n, axis=0), "sugar_bowl": np.repeat(np.eye(4)[None], n, axis=0)}
    return SimLog(t, z, z, z, np.ones(7), np.zeros((n, 2)), f, np.zeros((n, 3)), poses,
                  np.full(n, "spoon", dtype=object), {"sugar_bowl": f, "spoon": np.zeros(n)},
                  {"sugar_bowl": np.where(f > 0, body, ""), "spoon": np.full(n, "", dtype=object)}), X_WT


@pytest.mark.parametrize("body, passes", [("spoon", True), ("", True), ("panda_leftfinger", False)])
def test_a_dip_fails_where_the_hand_not_the_spoon_touches_the_bowl(body, passes):
    """The dip's contact is the spoon's: a finger pressing on the bowl (a hand held over it) fails
    ``dip_hand_apart`` and gives the spoon no contact; the spoon's own contact (or one whose body the log
    does not name) passes."""
    from tbbf_planner.sim.effects import _use_effect_results

    log, X_WT = _dip_log(body)
    p_T = scoop_point(SPOON, X_WT, np.eye(4))
    spot = (X_WT[:3, :3] @ p_T + X_WT[:3, 3])[:2]
    res = {r.name: r for r in _use_effect_results(0, _dip({"spot_O": spot.tolist(), "point_T": p_T.tolist()}), log)}
    hand = res["dip_hand_apart[0:sugar_bowl]"]
    assert hand.passed is passes and res["dip_contact[0:sugar_bowl]"].passed is passes
    assert hand.value == pytest.approx(0.0 if passes else 5.0)
    if passes:
        assert res["dip_spot[0:sugar_bowl]"].passed and res["dip_over_opening[0:sugar_bowl]"].passed
    else:
        assert "panda_leftfinger" in hand.detail and "dip_spot[0:sugar_bowl]" not in res
