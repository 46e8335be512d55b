"""Random, collision-free table layouts of a task's objects (and clutter) for the two scenarios.

:func:`sample_layout` is the entry point; its steps, in the order they run (and draw from the generator):
check the arguments, choose the distractors (scenario "com"), reject objects that cannot fit anywhere,
check the prescribed poses, then place the remaining objects largest first, restarting the whole layout
when one cannot be placed. The same generator state gives the same scene.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tbbf_planner._validate import check_str, finite_float, float_tuple
from tbbf_planner.camera import Camera
from tbbf_planner.data.distractors import distractor_pool
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import SCENARIOS, ObjectSpec, Scene, SceneObject, Table, Workspace

__all__ = ["sample_layout", "Reachable", "GEOMETRIC_WORKSPACE"]

logger = logging.getLogger(__name__)

#: A pose check ``(spec, x, y, yaw) -> bool`` for a task object (e.g. robot IK for a grasp).
Reachable = Callable[[ObjectSpec, float, float, float], bool]
Pose2D = tuple[float, float, float]  # (x, y, yaw) of an object frame O in W: m, m, rad

#: Where a layout drawn from the arm's geometric reach alone puts object centres: 0.30..0.70 m from the
#: base (x >= 0.25 m, |y| <= 0.45 m). Pass it as ``workspace`` with ``reachable=None`` for a layout that no
#: kinematic or planner check has filtered: only the reach, the table and the non-overlap of footprints.
GEOMETRIC_WORKSPACE = Workspace(r_min=0.30, r_max=0.70)

# Pose draws made per batch (vectorised) while placing one object.
_BATCH = 64


def _place_one(spec: ObjectSpec, placed: list[Pose2D], rng: np.random.Generator, ws: Workspace, table: Table,
               clearance: float, max_tries: int, reachable: Reachable | None) -> Pose2D | None:
    """Try up to ``max_tries`` random poses for ``spec`` clear of the ``placed`` footprints (x, y, radius);
    return (x, y, yaw) or None."""
    r = spec.footprint_radius
    x_lo, x_hi = ws.x_min, ws.r_max
    y_lo, y_hi = -ws.y_abs_max, ws.y_abs_max
    tx0, tx1, ty0, ty1 = table.bounds_xy
    P = np.array(placed, dtype=np.float64).reshape(-1, 3)
    tries = 0
    while tries < max_tries:
        n = min(_BATCH, max_tries - tries)
        xs = rng.uniform(x_lo, x_hi, n)
        ys = rng.uniform(y_lo, y_hi, n)
        yaws = rng.uniform(spec.yaw_range[0], spec.yaw_range[1], n)
        ok = ws.contains(xs, ys)
        ok &= (xs - r >= tx0) & (xs + r <= tx1) & (ys - r >= ty0) & (ys + r <= ty1)
        if len(P):
            dist = np.hypot(xs[:, None] - P[None, :, 0], ys[:, None] - P[None, :, 1])
            ok &= np.all(dist >= r + P[None, :, 2] + clearance, axis=1)
        for k in range(n):
            tries += 1
            if not ok[k]:
                continue
            x, y, yaw = float(xs[k]), float(ys[k]), float(yaws[k])
            if reachable is not None and not reachable(spec, x, y, yaw):
                continue
            return x, y, yaw
    return None


@dataclass(frozen=True)
class _Request:
    """The checked arguments of one :func:`sample_layout` call."""

    tasks: list[ObjectSpec]
    names: list[str]
    ws: Workspace
    table: Table
    camera: Camera
    fixed: dict[str, Pose2D]
    clearance: float
    max_tries: int
    restarts: int


def _check_request(task_objects: Sequence[ObjectSpec], scenario: str, rng: np.random.Generator,
                   fixed: Mapping[str, Pose2D] | None, max_tries: int, restarts: int, clearance: float,
                   workspace: Workspace | None, table: Table | None, camera: Camera | None) -> _Request:
    """Validate the arguments and fill in the defaults."""
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"rng is {type(rng).__name__}", field="rng", expected="a numpy.random.Generator")
    check_str(scenario, "scenario", "", SCENARIOS)
    ws = workspace or Workspace()
    table = table or Table()
    camera = camera or Camera.default()
    fixed = dict(fixed or {})
    clearance = finite_float(clearance, "clearance", "")
    if clearance < 0.0:
        raise ValidationError(f"clearance is {clearance}", field="clearance", expected=">= 0 m")
    if int(max_tries) < 1 or int(restarts) < 0:
        raise ValidationError(f"max_tries = {max_tries}, restarts = {restarts}", field="max_tries",
                              expected="max_tries >= 1 and restarts >= 0")
    tasks = list(task_objects)
    names = [s.name for s in tasks]
    for i, s in enumerate(tasks):
        if not isinstance(s, ObjectSpec):
            raise ValidationError(f"task_objects[{i}] is {type(s).__name__}", field=f"task_objects[{i}]",
                                  expected="an ObjectSpec")
    if len(set(names)) != len(names):
        raise ValidationError(f"task object names repeat: {names}", field="task_objects", expected="unique names")
    for n in fixed:
        if n not in names:
            raise ValidationError(f"fixed pose for unknown object {n!r}", field="fixed",
                                  expected=f"names among the task objects: {', '.join(names)}")
    return _Request(tasks, names, ws, table, camera, fixed, clearance, int(max_tries), int(restarts))


def _choose_distractors(req: _Request, scenario: str, distractors: int | Sequence[ObjectSpec] | None,
                        rng: np.random.Generator) -> list[ObjectSpec]:
    """The clutter of the layout: none for "sim"; for "com" the explicit specs, or ``distractors`` (None:
    3..6, drawn) entries drawn without replacement from :func:`distractor_pool`."""
    names = req.names
    if scenario == "sim":
        if distractors not in (None, 0) and not (isinstance(distractors, Sequence) and len(distractors) == 0):
            raise ValidationError("scenario 'sim' has only the task objects", field="distractors",
                                  expected="None or 0 for 'sim' (use scenario 'com' for clutter)")
        return []
    if distractors is None or isinstance(distractors, (int, np.integer)):
        pool = distractor_pool(req.tasks)
        k = int(rng.integers(3, 7)) if distractors is None else int(distractors)
        if not 0 <= k <= len(pool):
            raise ValidationError(f"{k} distractors requested, {len(pool)} available", field="distractors",
                                  expected=f"0..{len(pool)} (library entries not sharing a name or texture "
                                           "with a task object)")
        idx = rng.choice(len(pool), size=k, replace=False)
        return [pool[int(i)] for i in idx]
    extra = list(distractors)
    for i, s in enumerate(extra):
        if not isinstance(s, ObjectSpec):
            raise ValidationError(f"distractors[{i}] is {type(s).__name__}", field=f"distractors[{i}]",
                                  expected="an ObjectSpec")
    dn = [s.name for s in extra]
    if len(set(dn + names)) != len(dn) + len(names):
        raise ValidationError(f"distractor names {dn} repeat or clash with task objects {names}",
                              field="distractors", expected="unique names")
    return extra


def _check_fit(req: _Request, extra: list[ObjectSpec]) -> None:
    """Fail fast on an object (not fixed) that cannot fit anywhere in the workspace or on the table."""
    for s in req.tasks + extra:
        if s.name in req.fixed:
            continue
        r = s.footprint_radius
        if 2 * r > min(req.table.size) or r > req.ws.r_max:
            raise ValidationError(f"object {s.name!r} (footprint radius {r:.3f} m) cannot fit in the workspace",
                                  field="task_objects", expected="objects smaller than the workspace")


def _fixed_poses(req: _Request) -> dict[str, Pose2D]:
    """The prescribed poses, validated and checked not to overlap each other."""
    out: dict[str, Pose2D] = {}
    for n, pose in req.fixed.items():
        x, y, yaw = float_tuple(pose, 3, "fixed", f"object '{n}': ", what="(x, y, yaw)")
        spec = req.tasks[req.names.index(n)]
        for m, (x2, y2, _) in out.items():
            r2 = req.tasks[req.names.index(m)].footprint_radius
            if math.hypot(x - x2, y - y2) < spec.footprint_radius + r2 + req.clearance:
                raise ValidationError(f"fixed poses of {n!r} and {m!r} overlap", field="fixed",
                                      expected=f"footprints at least {req.clearance} m apart")
        out[n] = (x, y, yaw)
    return out


def _place_all(req: _Request, extra: list[ObjectSpec], fixed_placed: dict[str, Pose2D], rng: np.random.Generator,
               reachable: Reachable | None) -> tuple[dict[str, Pose2D], int]:
    """Place the free task objects (largest first), then the distractors (largest first), restarting the
    whole layout up to ``req.restarts`` times. Returns (poses by name, attempt index); raises
    :class:`ValidationError` naming the last object that could not be placed."""
    free_tasks = sorted((s for s in req.tasks if s.name not in fixed_placed), key=lambda s: -s.footprint_radius)
    order = [(s, True) for s in free_tasks] + [(s, False) for s in sorted(extra, key=lambda s: -s.footprint_radius)]
    last_fail: ObjectSpec | None = None
    for attempt in range(req.restarts + 1):
        poses = dict(fixed_placed)
        placed = [(x, y, req.tasks[req.names.index(n)].footprint_radius) for n, (x, y, _) in fixed_placed.items()]
        for spec, is_task in order:
            pose = _place_one(spec, placed, rng, req.ws, req.table, req.clearance, req.max_tries,
                              reachable if is_task else None)
            if pose is None:
                last_fail = spec
                logger.debug("layout attempt %d: %r could not be placed", attempt, spec.name)
                break
            poses[spec.name] = pose
            placed.append((pose[0], pose[1], spec.footprint_radius))
        else:
            return poses, attempt
    assert last_fail is not None
    total = req.max_tries * (req.restarts + 1)
    raise ValidationError(
        f"could not place object {last_fail.name!r} (footprint radius {last_fail.footprint_radius:.3f} m) after "
        f"{req.max_tries} tries in each of {req.restarts + 1} attempts ({total} draws)",
        field="task_objects" if last_fail in req.tasks else "distractors",
        expected=f"a layout with >= {req.clearance} m between footprints inside the workspace"
                 + (" that the reachability check accepts" if reachable is not None else ""),
    )


def sample_layout(
    task_objects: Sequence[ObjectSpec],
    scenario: str,
    rng: np.random.Generator,
    *,
    distractors: int | Sequence[ObjectSpec] | None = None,
    reachable: Reachable | None = None,
    fixed: Mapping[str, Pose2D] | None = None,
    max_tries: int = 2000,
    restarts: int = 10,
    clearance: float = 0.03,
    workspace: Workspace | None = None,
    table: Table | None = None,
    camera: Camera | None = None,
) -> Scene:
    """Sample a random, collision-free table layout.

    Object centres are drawn uniformly in the workspace (default: 0.30..0.75 m from the base, x >= 0.25 m,
    |y| <= 0.45 m), yaw uniformly in each object's ``yaw_range``; footprint circles keep at least
    ``clearance`` (m) between them and lie on the table. Objects are placed largest first; when one cannot be
    placed in ``max_tries`` draws the whole layout is restarted (up to ``restarts`` times).

    Args:
        task_objects: the objects the task acts on (always placed; the scene lists them first, in order).
        scenario: "sim" — only the task objects; "com" — plus 3..6 distractors from
            :data:`tbbf_planner.data.distractors.DISTRACTOR_LIBRARY` (those sharing a name or a non-generic
            texture with a task object are skipped, so clutter never looks like a task object).
        rng: the only source of randomness; the same generator state gives the same scene.
        distractors: "com" only: an int (how many, drawn from the library) or explicit specs; None draws
            3..6 at random.
        reachable: optional check ``(spec, x, y, yaw) -> bool`` (e.g. robot IK for a grasp), applied to task
            objects; a pose it rejects is resampled.
        fixed: task-object name -> (x, y, yaw) for objects whose pose is prescribed (not checked against the
            workspace or ``reachable``, but others keep clear of them).
        max_tries: pose draws per object per attempt.
        restarts: whole-layout retries after a failure.
        clearance: minimum gap between footprint circles, m.
        workspace, table, camera: defaults are :class:`Workspace`, :class:`Table`, :meth:`Camera.default`.

    Returns:
        A :class:`Scene` with ``X_WB`` = identity.

    Raises:
        ValidationError: bad arguments, or an object that could not be placed (named, with the tries made).
    """
    req = _check_request(task_objects, scenario, rng, fixed, max_tries, restarts, clearance, workspace, table,
                         camera)
    extra = _choose_distractors(req, scenario, distractors, rng)
    _check_fit(req, extra)
    poses, attempt = _place_all(req, extra, _fixed_poses(req), rng, reachable)
    objs = [SceneObject(s, *poses[s.name]) for s in req.tasks] + [SceneObject(s, *poses[s.name]) for s in extra]
    logger.info("sampled %s layout: %d task objects, %d distractors (attempt %d)", scenario, len(req.tasks),
                len(extra), attempt + 1)
    return Scene(table=req.table, objects=tuple(objs), camera=req.camera, X_WB=np.eye(4))
