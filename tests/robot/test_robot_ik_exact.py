"""PandaKinematics' inverse kinematics against a plain statement of its algorithm, bit for bit.

The solver's loop is written for speed (LAPACK's gesv called directly, the active set's test skipped while
no joint is at a limit, bounds kept per margin); the reference below states the same damped least squares
step by step with the public numpy calls. Every field of every result must be identical (not close): the
transfer's budget charges IK by its iterations, so a last-bit change could change plans.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from tbbf_planner.robot.kinematics import IKStatus, PandaKinematics, _check_pose, _det3  # noqa: E402
from tbbf_planner.errors import ValidationError  # noqa: E402


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics()


def _reference_solve(kin, T, q0, ptol, rtol, max_iters, lo, hi, null_gain, max_step):
    """The damped least squares of ``PandaKinematics._solve``, plainly."""
    model, data, fid = kin.model, kin.data, kin.tcp_frame_id
    q = np.clip(q0, lo, hi)
    at_limit = np.zeros(7, dtype=bool)
    pos_err = rot_err = math.inf
    pinned = []
    for it in range(max_iters + 1):
        pin.computeJointJacobians(model, data, q)
        X = pin.updateFramePlacement(model, data, fid)
        dX = X.actInv(T)
        err = pin.log6(dX).vector
        dp = T.translation - X.translation
        pos_err = math.sqrt(float(dp @ dp))
        rot_err = math.sqrt(float(err[3:] @ err[3:]))
        if pos_err <= ptol and rot_err <= rtol:
            return (q, pos_err, rot_err, it, at_limit), pinned
        if it == max_iters:
            break
        J = pin.Jlog6(dX.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        damping = 1e-6 + 1e-3 * float(err @ err)
        far = pos_err > 10.0 * ptol or rot_err > 10.0 * rtol
        z = null_gain * (kin.q_nominal - q) if far else np.zeros(7)
        free = None
        for _ in range(2):
            Jf = J if free is None else J * free
            zf = z if free is None else z * free
            y = np.linalg.solve(Jf @ Jf.T + damping * np.eye(6), err - Jf @ zf)
            dq = zf + Jf.T @ y
            blocked = ((q <= lo) & (dq < 0.0)) | ((q >= hi) & (dq > 0.0))
            if free is not None:
                blocked &= free
            if not blocked.any():
                break
            pinned.append(it)
            free = ~blocked if free is None else free & ~blocked
        step = float(np.abs(dq).max())
        if step > max_step:
            dq *= max_step / step
        q_new = q + dq
        at_limit = (q_new <= lo) | (q_new >= hi)
        q = np.minimum(np.maximum(q_new, lo), hi)
    return (q, pos_err, rot_err, max_iters, at_limit), pinned


def _cases(kin):
    """Targets and starts: reachable, far, out of reach, from joint limits, with small steps and no pull."""
    rng = np.random.default_rng(7)
    out = []
    for i in range(40):
        q_goal = rng.uniform(kin.lower + 0.05, kin.upper - 0.05)
        X = kin.fk(q_goal)
        if i % 4 == 1:
            X = X.copy()
            X[:3, 3] *= 1.8  # out of reach: runs to max_iters, usually pressed against limits
        if i % 4 == 2:
            q0 = np.where(rng.random(7) < 0.5, kin.lower, kin.upper)  # every joint starts at a limit
        elif i % 4 == 3:
            q0 = q_goal + rng.normal(0.0, 0.3, 7)
        else:
            q0 = rng.uniform(kin.lower, kin.upper)
        margin = (1e-4, 0.05, 0.0)[i % 3]
        opts = dict(ptol=1e-4, rtol=1e-3, max_iters=(60, 15, 200)[i % 3], null_gain=(0.02, 0.0)[i % 2],
                    max_step=(0.4, 0.05)[(i // 2) % 2])
        out.append((X, q0, margin, opts))
    return out


def test_solve_is_bit_identical_to_the_plain_algorithm(kin):
    pinned_cases = limit_cases = successes = 0
    for X, q0, margin, o in _cases(kin):
        T = pin.SE3(X[:3, :3].copy(), X[:3, 3].copy())
        lo, hi = kin.lower + margin, kin.upper - margin
        (q_r, pe_r, re_r, it_r, lim_r), pinned = _reference_solve(kin, T, q0, o["ptol"], o["rtol"], o["max_iters"],
                                                                  lo, hi, o["null_gain"], o["max_step"])
        q, pe, re, it, lim = kin._solve(T, q0, o["ptol"], o["rtol"], o["max_iters"], lo, hi, o["null_gain"],
                                        o["max_step"])
        assert q.tobytes() == q_r.tobytes() and lim.tobytes() == lim_r.tobytes()
        assert (pe, re, it) == (pe_r, re_r, it_r)
        pinned_cases += bool(pinned)
        limit_cases += bool(lim_r.any())
        successes += pe_r <= o["ptol"] and re_r <= o["rtol"]
    # the cases exercise every branch: converged, not converged, the active set, ending at a limit
    assert pinned_cases >= 5 and limit_cases >= 3 and 5 <= successes <= 35


def test_solve_with_crossed_bounds_is_bit_identical(kin):
    """Bounds with ``lo > hi`` in a joint (a margin wider than its half range) take the general branch."""
    rng = np.random.default_rng(5)
    for i in range(6):
        X = kin.fk(rng.uniform(kin.lower + 0.1, kin.upper - 0.1))
        lo, hi = kin.lower + 0.02, kin.upper - 0.02
        lo[i], hi[i] = 0.3, 0.1
        T = pin.SE3(X[:3, :3].copy(), X[:3, 3].copy())
        q0 = rng.uniform(kin.lower, kin.upper)
        (q_r, pe_r, re_r, it_r, lim_r), _ = _reference_solve(kin, T, q0, 1e-4, 1e-3, 40, lo, hi, 0.02, 0.4)
        q, pe, re, it, lim = kin._solve(T, q0, 1e-4, 1e-3, 40, lo, hi, 0.02, 0.4)
        assert q.tobytes() == q_r.tobytes() and lim.tobytes() == lim_r.tobytes()
        assert (pe, re, it) == (pe_r, re_r, it_r)


def test_ik_with_restarts_is_bit_identical_to_the_plain_algorithm(kin):
    """``ik`` on out-of-reach and reachable targets (restarts drawn from the seeded generator) against the
    reference attempts driven the same way."""
    rng = np.random.default_rng(11)
    for i in range(6):
        X = kin.fk(rng.uniform(kin.lower + 0.1, kin.upper - 0.1))
        if i % 2:
            X[:3, 3] *= 1.6
        r = kin.ik(X, max_iters=30, restarts=3, margin=0.05)
        T = pin.SE3(X[:3, :3].copy(), X[:3, 3].copy())
        lo, hi = kin.lower + 0.05, kin.upper - 0.05
        args = (1e-4, 1e-3, 30, lo, hi, 0.02, 0.4)
        (q, pe, re, total, lim), _ = _reference_solve(kin, T, kin.q_nominal, *args)
        best, used, gen = (q, pe, re, lim), 0, np.random.default_rng(0)
        if not (pe <= 1e-4 and re <= 1e-3):
            for used in range(1, 4):
                (q, pe, re, n, lim), _ = _reference_solve(kin, T, gen.uniform(lo, hi), *args)
                total += n
                if pe / 1e-4 + re / 1e-3 < best[1] / 1e-4 + best[2] / 1e-3:
                    best = (q, pe, re, lim)
                if pe <= 1e-4 and re <= 1e-3:
                    break
        assert r.q.tobytes() == best[0].tobytes()
        assert (r.position_error, r.rotation_error, r.iterations, r.restarts) == (best[1], best[2], total, used)
        assert r.ok == (best[1] <= 1e-4 and best[2] <= 1e-3)
        if not r.ok:
            assert r.status is (IKStatus.JOINT_LIMITS if best[3].any() else IKStatus.NOT_CONVERGED)


def test_pose_check_reads_the_determinants_sign(kin):
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = kin.fk(rng.uniform(kin.lower, kin.upper))[:3, :3]
        assert _det3(R) == pytest.approx(np.linalg.det(R), abs=1e-12)
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, 1.0, -1.0])  # orthonormal, a reflection
    with pytest.raises(ValidationError, match="rotation"):
        _check_pose(X)
    with pytest.raises(ValidationError, match="rotation"):
        kin.ik(X)
    _check_pose(kin.fk(kin.q_nominal))
