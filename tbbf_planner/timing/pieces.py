"""One timed piece of the trajectory (:class:`Piece`) and the builders of the simple ones: a hold, a
demonstration-timed cubic (Use, Rest, Delay) and a Ruckig rest-to-rest move (Grasp, Release).

A piece's ``evaluate(t)`` maps times ``t`` (k,) s from its start to ``(q, dq, ddq)``, each (k, 7); the
TOPPRA pieces are built by :class:`tbbf_planner.timing.toppra_piece.ToppraRetimer`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.interpolate import CubicSpline

from tbbf_planner.therbligs import Segment
from tbbf_planner.trajectory import GripperEvent

__all__ = ["Evaluator", "PieceMethod", "Piece", "PieceError", "PlanningLimits", "hold", "demo_timed",
           "ruckig_piece", "dwell_piece"]

#: ``t (k,) -> (q, dq, ddq)``, each (k, 7), with ``t`` in s from the piece's start.
Evaluator = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: How a piece is timed: the demonstration's pace, Ruckig, TOPPRA, or a stop while the gripper acts.
PieceMethod = Literal["demo-timing", "ruckig", "toppra", "gripper-dwell"]


class PieceError(RuntimeError):
    """A piece could not be planned (TOPPRA found no parameterisation, Ruckig failed)."""


@dataclass
class Piece:
    """A timed piece of one segment.

    Attributes:
        seg: the segment the piece times; ``segment``: its index in the path's segments.
        method: how the piece is timed.
        duration: s, before the uniform slow-down ``scale`` (the piece lasts ``duration * scale``).
        evaluate: the piece at its own (unscaled) times; :meth:`eval` applies ``scale``.
        scale: the verification's slow-down factor (1: none).
        drake_duration: s, Drake's Toppra on the same path (TOPPRA transports with the cross-check).
        note: for people (the piece table): why the piece fell back to TOPPRA, what the gripper does.
        gripper: the gripper event a ``gripper-dwell`` piece starts with (None: a dwell without one).
        demo_span: s of demonstration time the piece covers.
        knots: ``(a, b)``, the path's knots the piece runs from and to.
    """

    seg: Segment
    segment: int
    method: PieceMethod
    duration: float
    evaluate: Evaluator
    scale: float = 1.0
    drake_duration: float | None = None
    note: str = ""
    gripper: GripperEvent | None = None
    demo_span: float = 0.0
    knots: tuple[int, int] = (0, 0)

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, dq, ddq)`` at times ``t`` s from the start of the slowed piece."""
        q, dq, ddq = self.evaluate(np.clip(t / self.scale, 0.0, self.duration))
        return q, dq / self.scale, ddq / self.scale**2


@dataclass(frozen=True)
class PlanningLimits:
    """The limits the pieces are planned to: the datasheet's joint velocity, acceleration, jerk and
    torque limits times :class:`~tbbf_planner.timing.config.TimingConfig`'s fractions, each (7,)."""

    dq: np.ndarray
    ddq: np.ndarray
    dddq: np.ndarray
    tau: np.ndarray

    @classmethod
    def of(cls, limits, cfg) -> PlanningLimits:
        """From a :class:`tbbf_planner.robot.PandaLimits` and a ``TimingConfig``."""
        return cls(limits.dq_max * cfg.velocity_fraction, limits.ddq_max * cfg.acceleration_fraction,
                   limits.dddq_max * cfg.jerk_fraction, limits.tau_max * cfg.torque_fraction)


def hold(q0: np.ndarray) -> Evaluator:
    """The arm at rest at ``q0``."""

    def f(t):
        k = np.size(t)
        return np.repeat(q0[None], k, 0), np.zeros((k, 7)), np.zeros((k, 7))

    return f


def demo_timed(q: np.ndarray, t: np.ndarray, scale: float) -> tuple[Evaluator, float]:
    """``(evaluate, duration)``: the clamped cubic (at rest at both ends) through the knots ``q`` at their
    demonstration times ``t`` divided by ``scale``; a hold where the knots span no time."""
    tt = (t - t[0]) / scale
    if tt[-1] <= 1e-9 or q.shape[0] < 2:
        return hold(q[0]), 0.0
    sp = CubicSpline(tt, q, axis=0, bc_type="clamped")

    def f(x):
        return sp(x), sp(x, 1), sp(x, 2)

    return f, float(tt[-1])


def ruckig_piece(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray
                 ) -> tuple[Evaluator, float]:
    """``(evaluate, duration)``: Ruckig's time-optimal, jerk-limited rest-to-rest move from ``q0`` to
    ``q1`` (the synchronised straight joint line) under the velocity, acceleration and jerk limits.

    Raises:
        PieceError: Ruckig found no trajectory.
    """
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    inp = InputParameter(7)
    inp.current_position, inp.current_velocity, inp.current_acceleration = q0.tolist(), [0.0] * 7, [0.0] * 7
    inp.target_position, inp.target_velocity, inp.target_acceleration = q1.tolist(), [0.0] * 7, [0.0] * 7
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()
    traj = Trajectory(7)
    res = Ruckig(7).calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise PieceError(f"Ruckig failed ({res})")
    T = float(traj.duration)

    def f(t):
        out = [traj.at_time(float(x)) for x in np.atleast_1d(t)]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]), np.array([o[2] for o in out]))

    return f, T


def dwell_piece(seg: Segment, segment: int, q: np.ndarray, dwell: float, event: GripperEvent | None) -> Piece:
    """The arm at rest at ``q`` for ``dwell`` s while the gripper acts (``event``, at the dwell's start)."""
    note = f"{event.action} on {event.obj}" if event else "dwell"
    return Piece(seg, segment, "gripper-dwell", dwell, hold(q), note=note, gripper=event)
