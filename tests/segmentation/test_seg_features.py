"""The derived, layout-independent features that tell "turning a held object in place" from "carrying it"."""

import numpy as np
from scipy.spatial.transform import Rotation

from tbbf_planner.demo import NUM_FEATURES, P_WE, RVEC_WE
from tbbf_planner.segmentation.data import DERIVED_FEATURES, FEATURE_NAMES, features

RATE = 10.0


def _states(p: np.ndarray, rot: Rotation) -> np.ndarray:
    s = np.zeros((p.shape[0], NUM_FEATURES))
    s[:, P_WE] = p
    s[:, RVEC_WE] = rot.as_rotvec()
    return s


def _col(x: np.ndarray, name: str) -> np.ndarray:
    return x[:, FEATURE_NAMES.index(name)]


def test_names_and_shape():
    assert FEATURE_NAMES[-3:] == ("turn_win", "move_win", "turn_ratio")
    assert len(FEATURE_NAMES) == NUM_FEATURES + len(DERIVED_FEATURES)
    x = features(_states(np.zeros((1, 3)), Rotation.from_rotvec([[np.pi, 0, 0]])))
    assert x.shape == (1, len(FEATURE_NAMES)) and np.isfinite(x).all()
    assert features(np.zeros((0, NUM_FEATURES))).shape == (0, len(FEATURE_NAMES))


def test_carrying_vs_turning_in_place():
    n = 60
    t = np.arange(n) / RATE
    # carried: 0.2 m/s along x, tool down and not turning
    carry = features(_states(np.c_[0.2 * t, np.zeros(n), np.full(n, 0.3)],
                             Rotation.from_rotvec(np.tile([np.pi, 0.0, 0.0], (n, 1)))), RATE)
    # turned in place: the TCP stays put while the hand rotates about its own x axis at 1 rad/s
    turn_rot = Rotation.from_rotvec(np.tile([np.pi, 0.0, 0.0], (n, 1))) * Rotation.from_rotvec(np.c_[t, 0 * t, 0 * t])
    turn = features(_states(np.tile([0.4, 0.1, 0.3], (n, 1)), turn_rot), RATE)
    mid = slice(10, 50)
    np.testing.assert_allclose(_col(carry, "turn_win")[mid], 0.0, atol=1e-6)
    np.testing.assert_allclose(_col(carry, "move_win")[mid], 0.2, rtol=1e-4)  # 1 s window at 0.2 m/s
    np.testing.assert_allclose(_col(turn, "turn_win")[mid], 1.0, rtol=1e-4)
    np.testing.assert_allclose(_col(turn, "move_win"), 0.0, atol=1e-9)
    assert (_col(carry, "turn_ratio")[mid] < -3.0).all()  # carried: log(0.002 / 0.202)
    assert (_col(turn, "turn_ratio")[mid] > 3.0).all()  # turned in place: log(0.102 / 0.002)


def test_features_do_not_depend_on_where_the_motion_happens():
    n = 40
    t = np.arange(n) / RATE
    rot = Rotation.from_rotvec(np.tile([np.pi, 0.0, 0.0], (n, 1))) * Rotation.from_rotvec(np.c_[0 * t, 0.5 * t, 0 * t])
    p = np.c_[0.1 * t, 0.05 * t, 0.3 + 0 * t]
    a = features(_states(p, rot), RATE)
    yaw = Rotation.from_euler("z", 1.1)  # the same motion elsewhere on the table, turned about the vertical
    b = features(_states(yaw.apply(p) + [0.2, -0.3, 0.0], yaw * rot), RATE)
    for name in ("turn_win", "move_win", "turn_ratio"):
        np.testing.assert_allclose(_col(a, name), _col(b, name), atol=1e-5, err_msg=name)
