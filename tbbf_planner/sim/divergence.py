"""A simulation whose state runs away is stopped with a diagnosis: :func:`find_divergence`.

A discrete contact step can put energy into a light body it resolves badly (a thin plate landing on an
edge, a body squeezed between two stiff contacts); its speed then grows by orders of magnitude per step
until the state is non-finite, and Drake may abort the process on the non-finite state before any
exception reaches Python. The run loop therefore checks the plant's state after every logged step: a
non-finite entry, or an object moving faster than ``SimConfig.max_object_speed`` (m/s) or turning faster
than ``max_object_spin`` (rad/s), stops the run as a simulation error that names the object, its speed
and the simulated time. The bounds are far above anything the tasks' motions impart (the arm's tool moves
at under 2 m/s; an object falling 1 m reaches 4.4 m/s), and a diverging body passes them a few steps
before its state becomes non-finite.

Imported only when a simulation is built (it imports nothing heavy itself but works on a Drake plant).
"""

from __future__ import annotations

import numpy as np

__all__ = ["find_divergence", "state_indices"]


def state_indices(bodies: dict) -> np.ndarray:
    """The objects' free-body velocity indices in the plant's, for :func:`find_divergence`'s ``index``:
    ``(K, 6)`` (angular, translational), one row per body of ``bodies`` in its order."""
    iv = [np.arange(b.floating_velocities_start_in_v(), b.floating_velocities_start_in_v() + 6)
          for b in bodies.values()]
    return np.array(iv, dtype=int).reshape(-1, 6)


def find_divergence(plant, plant_context, bodies: dict, robot_v: np.ndarray, robot_q: np.ndarray,
                    max_speed: float, max_spin: float, index: np.ndarray | None = None) -> str | None:
    """What has run away in the plant's state, or None.

    Args:
        plant, plant_context: the ``MultibodyPlant`` and its context.
        bodies: object name -> its free body.
        robot_v, robot_q: the indices of the robot's velocities and positions in the plant's.
        max_speed: m/s, max_spin: rad/s, the bounds on an object's translational and angular speed.
        index: :func:`state_indices` of ``bodies``, if given: the common case (everything finite and
            within the bounds) is then one vectorised test; the diagnosis is the same either way.

    Returns:
        a diagnosis naming the objects (or the robot) whose state is non-finite or beyond the bounds,
        with their speeds; None if the state is finite and within them.
    """
    q = plant.GetPositions(plant_context)
    v = plant.GetVelocities(plant_context)
    if index is not None and _quiet(q, v, index, max_speed, max_spin):
        return None
    found = []
    for name, body in bodies.items():
        i, j = body.floating_positions_start(), body.floating_velocities_start_in_v()
        qb, vb = q[i:i + 7], v[j:j + 6]
        if not (np.all(np.isfinite(qb)) and np.all(np.isfinite(vb))):
            found.append(f"object {name!r}: non-finite state")
            continue
        spin, speed = float(np.linalg.norm(vb[:3])), float(np.linalg.norm(vb[3:]))
        if speed > max_speed or spin > max_spin:
            found.append(f"object {name!r}: {speed:.3g} m/s, {spin:.3g} rad/s (bounds {max_speed:g} m/s, "
                         f"{max_spin:g} rad/s)")
    if not (np.all(np.isfinite(q[robot_q])) and np.all(np.isfinite(v[robot_v]))):
        found.append("the robot: non-finite state")
    return "; ".join(found) if found else None


def _quiet(q: np.ndarray, v: np.ndarray, index: np.ndarray, max_speed: float, max_spin: float) -> bool:
    """Whether the whole state is finite and every object within the bounds: then :func:`find_divergence`
    has nothing to report (its per-object test decides everything else)."""
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        return False
    vb = v[index]
    if vb.size == 0:
        return True
    spin = np.sqrt(np.einsum("ij,ij->i", vb[:, :3], vb[:, :3]))
    speed = np.sqrt(np.einsum("ij,ij->i", vb[:, 3:], vb[:, 3:]))
    return bool(speed.max() <= max_speed and spin.max() <= max_spin)
