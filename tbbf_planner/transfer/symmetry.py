"""The rotational symmetries of an object's shape about its own z axis, and the symmetric equivalents of
its new pose that retargeting may use (the same occupied space, turned: a box grasped from its other
side)."""

from __future__ import annotations

import math

import numpy as np

from tbbf_planner.geometry import pose_inv

__all__ = ["rz", "symmetric_frame", "symmetric_turns", "yaw_symmetry", "yaw_of"]

_SYM_TOL = 1e-6


def rz(a: float) -> np.ndarray:
    """The pose (4, 4) turned by ``a`` rad about z."""
    X = np.eye(4)
    c, si = math.cos(a), math.sin(a)
    X[:2, :2] = [[c, -si], [si, c]]
    return X


def _primitives(spec) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(shape, size, X_OP)`` of each primitive of an object (a plain object is its own primitive)."""
    if getattr(spec, "shape", None) == "composite":
        return [(p.shape, np.asarray(p.size, float), np.asarray(p.X_OP, float)) for p in spec.parts]
    return [(spec.shape, np.asarray(spec.size, float), np.eye(4))]


def _same_primitive(shape: str, size: np.ndarray, XA: np.ndarray, XB: np.ndarray) -> bool:
    """Whether a primitive of ``shape``/``size`` posed at ``XA`` occupies the same space as at ``XB``."""
    if not np.allclose(XA[:3, 3], XB[:3, 3], atol=_SYM_TOL):
        return False
    R = XB[:3, :3].T @ XA[:3, :3]  # A in B's frame
    if not np.allclose(R[:, 2], [0.0, 0.0, 1.0], atol=_SYM_TOL):
        return False  # both extend from z = 0 along their +z axis: the axes must coincide
    if shape == "cylinder":
        return True
    x = R[:2, 0]
    if np.allclose(np.abs(x), [1.0, 0.0], atol=_SYM_TOL):
        return True  # a half turn (or none) about the box's own axis
    square = abs(float(size[0]) - float(size[1])) <= _SYM_TOL
    return square and np.allclose(np.abs(x), [0.0, 1.0], atol=_SYM_TOL)


def yaw_symmetry(spec) -> float:
    """The rotational symmetry of an object's shape about its own z axis, from its geometry: ``0.0`` for a
    continuous one (a cylinder, or coaxial cylinders), else the smallest turn that maps the shape onto
    itself — ``π/2`` (square box footprint), ``π`` (box), ``2π`` (none)."""
    prims = _primitives(spec)
    if not prims:
        return 2 * math.pi
    if all(sh == "cylinder" and np.allclose(X[:2, 3], 0.0, atol=_SYM_TOL)
           and np.allclose(X[:3, 2], [0.0, 0.0, 1.0], atol=_SYM_TOL) for sh, _, X in prims):
        return 0.0
    for period in (math.pi / 2, math.pi):
        Rz = rz(period)
        ok = True
        for sh, size, X in prims:
            XA = Rz @ X
            if not any(sh == sh2 and np.allclose(size, size2, atol=_SYM_TOL) and _same_primitive(sh, size, XA, X2)
                       for sh2, size2, X2 in prims):
                ok = False
                break
        if ok:
            return period
    return 2 * math.pi


def yaw_of(X: np.ndarray) -> float:
    """rad, the heading (turn about z) of the pose ``X``."""
    return math.atan2(X[1, 0], X[0, 0])


def symmetric_frame(spec, X_WO_new: np.ndarray, X_WO_demo: np.ndarray) -> tuple[np.ndarray, float]:
    """The symmetric equivalent of ``X_WO_new`` (the same occupied space: ``X_WO_new · Rz(k σ)`` with σ the
    shape's :func:`yaw_symmetry`) whose heading is nearest the demonstration's, so that the retargeted hand
    turns as little as the shape allows — the grasp a demonstrator would have chosen. Returns the pose and
    the turn ``k σ`` (rad). For a continuous symmetry the heading change is removed entirely."""
    X_WO_new = np.asarray(X_WO_new, float)
    if spec is None:
        return X_WO_new, 0.0
    sigma = yaw_symmetry(spec)
    if sigma >= 2 * math.pi - 1e-9:
        return X_WO_new, 0.0
    d = yaw_of(X_WO_new @ pose_inv(np.asarray(X_WO_demo, float)))  # heading change of the object
    if sigma <= 0.0:
        turn = -d
    else:
        turn = -sigma * round(d / sigma)
    if abs(turn) < 1e-12:
        return X_WO_new, 0.0
    return X_WO_new @ rz(turn), turn


def symmetric_turns(spec, X_WO_new: np.ndarray, X_WO_demo: np.ndarray, n_continuous: int = 8) -> list[float]:
    """Every symmetry turn of an object worth trying (rad, about its own z axis), the nearest-heading one
    (:func:`symmetric_frame`) first: all equivalents of a discrete symmetry, or for a continuous one the
    headings ``d + turn`` on a grid of ``n_continuous`` directions."""
    X0, t0 = symmetric_frame(spec, X_WO_new, X_WO_demo)
    sigma = 2 * math.pi if spec is None else yaw_symmetry(spec)
    if sigma >= 2 * math.pi - 1e-9:
        return [0.0]
    out = [t0]
    if sigma > 0.0:
        m = int(round(2 * math.pi / sigma))
        out += [t0 + sigma * j for j in range(1, m)]
    else:
        out += [t0 + 2 * math.pi * j / n_continuous for j in range(1, n_continuous)]
    return [float((a + math.pi) % (2 * math.pi) - math.pi) if abs(a) > math.pi else float(a) for a in out]
