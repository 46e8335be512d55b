"""The scene's objects as rigid bodies: mass properties and the hydroelastic mesh resolution.

An object's mass is spread over its primitives (box / cylinder parts) by volume; its body frame is O,
the centre of its bottom face. Only numpy is imported here.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mass_properties", "mesh_resolution_hint"]

#: m, the smallest resolution hint of a hydroelastic mesh.
MIN_RESOLUTION_HINT = 0.005


def _central_inertia(shape: str, size, mass: float) -> np.ndarray:
    if shape == "box":
        a, b, c = size
        return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    r, h = size
    ixx = mass * (3 * r * r + h * h) / 12.0
    return np.diag([ixx, ixx, 0.5 * mass * r * r])


def _volume(shape: str, size) -> float:
    return float(np.prod(size)) if shape == "box" else math.pi * size[0] ** 2 * size[1]


def mass_properties(spec) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass in O (m, (3,)) and central inertia in O (kg·m², (3, 3)) of the
    :class:`~tbbf_planner.scene.ObjectSpec` ``spec``, its mass spread over its primitives by volume."""
    prims = spec.primitives()
    vols = np.array([_volume(s, size) for s, size, *_ in prims])
    masses = spec.mass * vols / vols.sum()
    coms, inertias = [], []
    for (shape, size, X_OP, *_), m in zip(prims, masses):
        h = size[2] if shape == "box" else size[1]
        coms.append(X_OP[:3, :3] @ np.array([0.0, 0.0, h / 2]) + X_OP[:3, 3])
        R = X_OP[:3, :3]
        inertias.append(R @ _central_inertia(shape, size, m) @ R.T)
    com = np.sum([m * c for m, c in zip(masses, coms)], axis=0) / spec.mass
    I = np.zeros((3, 3))
    for m, c, Ic in zip(masses, coms, inertias):
        d = c - com
        I += Ic + m * (d @ d * np.eye(3) - np.outer(d, d))
    return spec.mass, com, I


def mesh_resolution_hint(min_size: float, radius: float | None, sagitta: float) -> float:
    """m, the hydroelastic resolution hint of a primitive (``ContactConfig.mesh_sagitta``).

    ``min_size``: its smallest dimension; ``radius``: a cylinder's (None: a box, whose mesh ignores the
    hint). A circle of radius r cut into chords of length h is off by the sagitta h² / (8 r) at most, so
    a cylinder's hint is the chord ``sqrt(8 r sagitta)`` unless its smallest dimension is larger; the
    hint is at least :data:`MIN_RESOLUTION_HINT`.
    """
    hint = max(float(min_size), MIN_RESOLUTION_HINT)
    if radius is not None and sagitta > 0:
        hint = max(hint, math.sqrt(8.0 * float(radius) * float(sagitta)))
    return hint
