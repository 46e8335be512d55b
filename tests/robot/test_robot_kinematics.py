"""PandaKinematics (Pinocchio): FK, Jacobian, dynamics, IK, IK tracking."""

from __future__ import annotations

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.geometry import make_pose, rot_x, rot_z

pin = pytest.importorskip("pinocchio")

from tbbf_planner.robot.kinematics import IKStatus, PandaKinematics  # noqa: E402


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


def _random_q(kin, rng, n, margin=0.05):
    return rng.uniform(kin.lower + margin, kin.upper - margin, size=(n, 7))


def _pose_errors(X_a, X_b):
    dp = np.linalg.norm(X_a[:3, 3] - X_b[:3, 3])
    c = (np.trace(X_a[:3, :3].T @ X_b[:3, :3]) - 1.0) / 2.0
    return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))


def test_model_is_seven_dof_with_finger_mass(kin):
    assert kin.model.nq == kin.model.nv == 7
    assert kin.tcp_frame_id == kin.model.getFrameId("tcp")
    full = pin.buildModelFromUrdf(str(kin.description.urdf_path))
    assert full.nq == 9
    mass = lambda m: sum(i.mass for i in m.inertias)  # noqa: E731
    assert mass(kin.model) == pytest.approx(mass(full), abs=1e-12)  # locked fingers keep their inertia
    np.testing.assert_array_equal(kin.lower, kin.limits.q_min)
    assert kin.within_limits(kin.q_nominal) and not kin.within_limits(kin.upper + 1e-3)
    assert not kin.within_limits(kin.upper, margin=1e-3)


def test_fk_tcp_is_hand_tcp_of_urdf_and_points_down_at_nominal(kin):
    rng = np.random.default_rng(0)
    for q in _random_q(kin, rng, 20):
        np.testing.assert_allclose(kin.fk(q), kin.frame_pose(q, "panda_hand_tcp"), atol=1e-12)
        X_WH = kin.frame_pose(q, "panda_hand")
        np.testing.assert_allclose(kin.fk(q), X_WH @ kin.description.X_HE, atol=1e-12)
    X = kin.fk(kin.q_nominal)
    assert X[2, 2] == pytest.approx(-1.0, abs=1e-3)  # tool z axis down
    np.testing.assert_allclose(X[:3, 3], [0.307, 0.0, 0.487], atol=2e-3)


def test_fk_batch_matches_fk(kin):
    Q = _random_q(kin, np.random.default_rng(1), 30)
    Xs = kin.fk_batch(Q)
    assert Xs.shape == (30, 4, 4)
    for q, X in zip(Q, Xs):
        np.testing.assert_array_equal(X, kin.fk(q))


def test_jacobian_is_linear_first_world_aligned(kin):
    rng = np.random.default_rng(2)
    for q in _random_q(kin, rng, 10):
        J = kin.jacobian(q)
        assert J.shape == (6, 7)
        X0 = kin.fk(q)
        h = 1e-7
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            X1 = kin.fk(q + dq)
            v = (X1[:3, 3] - X0[:3, 3]) / h
            W = (X1[:3, :3] @ X0[:3, :3].T - np.eye(3)) / h
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            np.testing.assert_allclose(J[:3, j], v, atol=1e-5)
            np.testing.assert_allclose(J[3:, j], w, atol=1e-5)


def test_manipulability(kin):
    assert kin.manipulability(kin.q_nominal) == pytest.approx(0.08, abs=0.005)
    assert kin.manipulability(pin.neutral(kin.model)) < 1e-6
    assert kin.min_singular_value(pin.neutral(kin.model)) < 1e-6
    assert kin.min_singular_value(kin.q_nominal) > 0.05


def test_dynamics_consistency(kin):
    rng = np.random.default_rng(3)
    for q in _random_q(kin, rng, 10):
        dq, ddq = rng.normal(size=7), rng.normal(size=7)
        g = kin.gravity(q)
        np.testing.assert_allclose(kin.inverse_dynamics(q, np.zeros(7), np.zeros(7)), g, atol=1e-12)
        M = kin.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        tau = kin.inverse_dynamics(q, np.zeros(7), ddq)
        np.testing.assert_allclose(tau, M @ ddq + g, atol=1e-10)
        assert kin.inverse_dynamics(q, dq, ddq).shape == (7,)
    # Static: the arm's weight is carried by joint 2 and 4 at the nominal posture.
    g0 = kin.gravity(kin.q_nominal)
    assert abs(g0[0]) < 1e-9 and abs(g0[1]) > 1.0


def test_input_validation(kin):
    with pytest.raises(ValidationError, match="q"):
        kin.fk(np.zeros(6))
    with pytest.raises(ValidationError):
        kin.jacobian([0, 0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValidationError, match="frame_name"):
        kin.frame_pose(kin.q_nominal, "no_such_link")
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(ValidationError, match="X_WE_target"):
        kin.ik(bad, kin.q_nominal)
    with pytest.raises(ValidationError, match="Q"):
        kin.fk_batch(np.zeros((3, 6)))


def test_ik_round_trip_from_perturbed_start(kin):
    rng = np.random.default_rng(4)
    Q = _random_q(kin, rng, 100)
    for q in Q:
        X = kin.fk(q)
        q0 = np.clip(q + rng.normal(0.0, 0.1, 7), kin.lower, kin.upper)
        r = kin.ik(X, q0)
        assert r.status is IKStatus.SUCCESS, r
        dp, dr = _pose_errors(kin.fk(r.q), X)
        assert dp <= 1e-4 and dr <= 1e-3
        assert r.position_error == pytest.approx(dp, abs=1e-12)
        assert kin.within_limits(r.q)


def test_ik_tabletop_tool_down_from_nominal(kin):
    rng = np.random.default_rng(5)
    for _ in range(60):
        p = [rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.4)]
        X = make_pose(rot_x(np.pi) @ rot_z(rng.uniform(-np.pi / 2, np.pi / 2)), p)
        r = kin.ik(X)  # from q_nominal
        assert r.ok, (p, r)
        dp, dr = _pose_errors(kin.fk(r.q), X)
        assert dp <= 1e-4 and dr <= 1e-3 and kin.within_limits(r.q)


def test_ik_unreachable_reports_failure_deterministically(kin):
    X = make_pose(rot_x(np.pi), [1.5, 0.0, 0.3])  # beyond the 0.855 m reach
    r1 = kin.ik(X, kin.q_nominal, restarts=3, max_iters=30)
    r2 = kin.ik(X, kin.q_nominal, restarts=3, max_iters=30)
    assert r1.status in (IKStatus.NOT_CONVERGED, IKStatus.JOINT_LIMITS)
    assert not r1.ok and r1.restarts == 3 and r1.position_error > 0.5
    np.testing.assert_array_equal(r1.q, r2.q)
    assert kin.within_limits(r1.q)


def test_ik_warm_start_is_fast(kin):
    import time

    rng = np.random.default_rng(6)
    q = kin.q_nominal.copy()
    Xs = []
    for _ in range(200):
        q = np.clip(q + rng.normal(0.0, 0.01, 7), kin.lower + 0.1, kin.upper - 0.1)
        Xs.append(kin.fk(q))
    q = kin.ik(Xs[0]).q
    t0 = time.process_time()  # this process's CPU time: the wall clock of a shared machine says little
    for X in Xs:
        r = kin.ik(X, q)
        assert r.ok
        q = r.q
    per_call = (time.process_time() - t0) / len(Xs)
    assert per_call < 1e-3, f"{per_call * 1e3:.3f} ms per warm-started IK call"


def test_ik_track_cartesian_line_is_continuous(kin):
    n = 200
    s = np.linspace(0.0, 1.0, n)
    R = rot_x(np.pi) @ rot_z(0.3)
    p0, p1 = np.array([0.35, -0.25, 0.15]), np.array([0.6, 0.3, 0.35])
    Xs = np.array([make_pose(R, p0 + si * (p1 - p0)) for si in s])
    res = kin.ik_track(Xs, kin.q_nominal)
    Q, ok = res
    assert res.status is IKStatus.SUCCESS and ok.all() and res.first_failure is None
    assert Q.shape == (n, 7)
    assert res.max_joint_step < 0.05  # 1.4 mm per frame: small, smooth joint steps, no branch flip
    for q, X in zip(Q, Xs):
        dp, dr = _pose_errors(kin.fk(q), X)
        assert dp <= 1e-4 and dr <= 1e-3
    # A smooth path: second differences stay small compared with first differences.
    assert np.abs(np.diff(Q, 2, axis=0)).max() < 0.01


def test_ik_track_reports_unreachable_frames(kin):
    R = rot_x(np.pi)
    Xs = np.array([make_pose(R, [0.4 + 0.05 * i, 0.0, 0.3]) for i in range(12)])  # runs out of reach
    res = kin.ik_track(Xs, kin.q_nominal, max_iters=40)
    assert res.ok[0] and not res.ok[-1]
    assert res.status is not IKStatus.SUCCESS and res.first_failure is not None
    assert all(kin.within_limits(q) for q in res.q)
