"""The 1 kHz verification of a piece against the Panda's datasheet limits, and the uniform slow-down
that makes a piece hold them.

Slowing a piece by ``k`` (its time scaled by ``k``) divides velocity by ``k``, acceleration by ``k²`` and
jerk by ``k³``, so one step makes the kinematic limits hold by construction (TOPPRA's grid is known to
leave violations between grid points). Torque has a static part that does not scale, so its factor is
iterated.
"""

from __future__ import annotations

import math

import numpy as np

from tbbf_planner.timing.config import TimingConfig
from tbbf_planner.timing.pieces import Piece

__all__ = ["FAMILIES", "verify", "slowdown_factor", "slow_to_limits"]

#: The limit families :func:`verify` reports, in its order.
FAMILIES = ("position", "velocity", "acceleration", "jerk", "torque")
#: Slow-down steps :func:`slow_to_limits` takes at most.
MAX_SLOWDOWN_STEPS = 6


def verify(piece: Piece, payload_w: np.ndarray, kin, limits, rate_hz: float) -> dict[str, float]:
    """The largest use of each limit family over ``piece`` sampled at ``rate_hz`` (1: at the limit).

    Position is ``|q - mid-range| / half-range``; velocity, acceleration and jerk (the finite difference
    of the acceleration) are against the datasheet limits of ``limits``; torque is inverse dynamics with
    ``kin`` (on a subsample of at most ~400 points: it is smooth) minus the external wrench
    ``payload_w`` mapped through the Jacobian.
    """
    T = piece.duration * piece.scale
    if T <= 0:
        return {fam: 0.0 for fam in FAMILIES}
    dt = 1.0 / rate_hz
    t = np.arange(0.0, T + 0.5 * dt, dt)
    t[-1] = min(t[-1], T)
    q, dq, ddq = piece.eval(t)
    jerk = np.gradient(ddq, t, axis=0) if t.size > 2 else np.zeros_like(ddq)
    stride = max(1, t.size // 400)
    tau = np.array([kin.inverse_dynamics(q[i], dq[i], ddq[i]) -
                    (kin.jacobian(q[i]).T @ payload_w if np.any(payload_w) else 0.0)
                    for i in range(0, t.size, stride)])
    lo, hi = np.asarray(limits.q_min), np.asarray(limits.q_max)
    return {
        "position": float((np.abs(q - 0.5 * (hi + lo)) / (0.5 * (hi - lo))).max()),
        "velocity": float((np.abs(dq) / limits.dq_max).max()),
        "acceleration": float((np.abs(ddq) / limits.ddq_max).max()),
        "jerk": float((np.abs(jerk) / limits.dddq_max).max()),
        "torque": float((np.abs(tau) / limits.tau_max).max()),
    }


def slowdown_factor(ratios: dict[str, float], cfg: TimingConfig) -> float:
    """The uniform slow-down that brings the kinematic families back to ``cfg``'s fractions, and the
    torque to its fraction where it is over the datasheet limit (Ruckig's pieces know no torque, and a
    short time-optimal Grasp approach can exceed it); at least 1."""
    r = ratios
    k_tau = math.sqrt(r["torque"] / cfg.torque_fraction) if r["torque"] > 1.0 else 1.0
    return max(r["velocity"] / cfg.velocity_fraction, math.sqrt(r["acceleration"] / cfg.acceleration_fraction),
               (r["jerk"] / cfg.jerk_fraction) ** (1 / 3), k_tau, 1.0)


def slow_to_limits(piece: Piece, payload_w: np.ndarray, kin, limits, cfg: TimingConfig
                   ) -> tuple[dict[str, float], list[float]]:
    """Verify ``piece`` and slow it (``piece.scale``, in place) until it holds the limits, in at most
    :data:`MAX_SLOWDOWN_STEPS` steps (each 0.2 % beyond the factor).

    Returns:
        The last verification's ratios (taken before the last step where all steps were used) and the
        piece's scale after each step (empty: the piece was not slowed).
    """
    scales: list[float] = []
    for _ in range(MAX_SLOWDOWN_STEPS):
        r = verify(piece, payload_w, kin, limits, cfg.verify_rate_hz)
        k = slowdown_factor(r, cfg)
        if k <= 1.0 + 1e-9:
            break
        piece.scale *= k * 1.002
        scales.append(piece.scale)
    return r, scales
