"""The Panda in Drake's ``RenderEngineVtk``: its links as meshes posed by the project's robot model.

The project's robot description (:func:`tbbf_planner.robot.description.load_description`) is parsed into
a ``MultibodyPlant`` (:func:`tbbf_planner.robot.drake_plant.add_panda`) on the render's own ``SceneGraph``.
Its URDF's visual meshes are COLLADA (``.dae``), which the VTK engine does not draw, so each link gets a
perception geometry of its own: the link's mesh of the same distribution (``meshes/collision/<link>.stl``,
the published link hulls, at the pose the full ``panda.urdf`` gives the link's visual), converted once
to Wavefront OBJ with flat normals (the engine reads ``.obj``) and cached in the temporary folder. Links
without such a mesh are drawn with their primitive collision shapes. Every robot geometry carries the
render label :data:`ROBOT_LABEL`; the arm is light grey, as the real arm's white links look under a
table lamp.

:func:`add_arm` adds the arm to a ``DiagramBuilder`` (before the diagram is built);
:func:`set_arm` poses it in a context; :func:`robot_label_image` renders the arm alone from a camera (a
cached engine, so a robot self-filter costs one label render, about 20-40 ms, after the first);
:func:`robot_depth_image` renders its depth as well (one depth render more).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ModelError, ValidationError

logger = logging.getLogger(__name__)

__all__ = ["ROBOT_LABEL", "add_arm", "set_arm", "robot_label_image", "robot_depth_image", "check_q_arm"]

#: the render label of every robot geometry (objects are 1..N; a scene never has this many)
ROBOT_LABEL = 30000
#: the arm's diffuse colour (RGBA)
ARM_RGBA = (0.82, 0.82, 0.84, 1.0)


def check_q_arm(q_arm, field: str = "robot_q") -> np.ndarray:
    """``q_arm`` as a finite (7,) float array, else a named error."""
    q = np.asarray(q_arm, dtype=float)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValidationError(f"got shape {q.shape}", field=field, expected="7 finite joint angles, rad")
    return q


def _stl_to_obj(stl: Path, out: Path) -> None:
    """Write the binary or ASCII STL ``stl`` as an OBJ (vertices, one flat normal per face) to ``out``."""
    from tbbf_planner.io import atomic_write_bytes

    raw = stl.read_bytes()
    n = int(np.frombuffer(raw[80:84], "<u4")[0]) if len(raw) >= 84 else 0
    if len(raw) == 84 + 50 * n and n > 0:
        rec = np.frombuffer(raw[84:], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
        tri = rec["v"].astype(np.float64)
    else:  # ASCII: 'vertex x y z' lines, three per facet
        words = raw.decode("ascii", "replace").split()
        vs = [float(w) for i, k in enumerate(words) if k == "vertex" for w in words[i + 1:i + 4]]
        tri = np.asarray(vs, np.float64).reshape(-1, 3, 3)
    if not len(tri):
        raise ModelError("no triangles", file=stl, expected="an STL mesh")
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in tri.reshape(-1, 3)]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in nrm]
    lines += [f"f {3 * i + 1}//{i + 1} {3 * i + 2}//{i + 1} {3 * i + 3}//{i + 1}" for i in range(len(tri))]
    atomic_write_bytes(out, ("\n".join(lines) + "\n").encode(), overwrite=True)


def _origin(el) -> np.ndarray:
    from tbbf_planner.robot.description import rpy_to_matrix

    X = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        X[:3, :3] = rpy_to_matrix([float(v) for v in o.get("rpy", "0 0 0").split()])
        X[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
    return X


@functools.lru_cache(maxsize=1)
def _link_meshes() -> dict[str, tuple[str, np.ndarray]]:
    """link name -> (OBJ path, X_LG) of the link hulls (module docstring); {} when the files are absent."""
    from tbbf_planner.robot.description import load_description

    desc = load_description()
    full = desc.urdf_path.with_name("panda.urdf")
    if not full.is_file():
        logger.warning("no %s: the arm is drawn with its collision primitives", full)
        return {}
    cache = Path(tempfile.gettempdir()) / f"tbbf_planner_arm_{os.getuid() if hasattr(os, 'getuid') else 0}"
    cache.mkdir(parents=True, exist_ok=True)
    out = {}
    for link in ET.parse(full).getroot().iter("link"):
        vis = link.find("visual")
        mesh = vis.find("geometry/mesh") if vis is not None else None
        if mesh is None:
            continue
        stl = full.parent.parent / "meshes" / "collision" / (Path(mesh.get("filename", "")).stem + ".stl")
        if not stl.is_file():
            continue
        key = hashlib.sha1(stl.read_bytes()).hexdigest()[:12]
        obj = cache / f"{stl.stem}_{key}.obj"
        if not obj.is_file():
            _stl_to_obj(stl, obj)
        out[link.get("name")] = (str(obj), _origin(vis))
    return out


def add_arm(builder):
    """Add a ``MultibodyPlant`` with the Panda (module docstring) and its ``SceneGraph`` to ``builder``;
    returns ``(plant, scene_graph, panda)``: the finalized plant, the scene graph (for the scene's own
    geometry and the render engine) and its :class:`~tbbf_planner.robot.drake_plant.PandaPlant`."""
    from pydrake.geometry import GeometryInstance, Mesh, MakePhongIllustrationProperties, PerceptionProperties
    from pydrake.geometry import RenderLabel, Rgba, Role
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    from tbbf_planner.robot.drake_plant import add_panda, finalize_panda

    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    handles = add_panda(plant, add_gripper_actuators=False)
    meshes = _link_meshes()
    inspector = scene_graph.model_inspector()

    def props():
        p = PerceptionProperties()
        p.AddProperty("phong", "diffuse", Rgba(*ARM_RGBA))
        p.AddProperty("label", "id", RenderLabel(ROBOT_LABEL))
        return p

    for body in handles.bodies:
        name = body.name()
        if name in meshes:
            path, X_LG = meshes[name]
            shapes = [(Mesh(path), RigidTransform(RotationMatrix(X_LG[:3, :3]), X_LG[:3, 3]))]
        else:  # the link's primitive collision shapes
            gids = plant.GetCollisionGeometriesForBody(body)
            shapes = [(inspector.GetShape(g).Clone(), inspector.GetPoseInFrame(g)) for g in gids]
        for i, (shape, X_BG) in enumerate(shapes):
            g = GeometryInstance(X_BG, shape, f"arm_{name}_{i}")
            g.set_perception_properties(props())
            g.set_illustration_properties(MakePhongIllustrationProperties(list(ARM_RGBA)))
            plant.RegisterVisualGeometry(body, g)
    panda = finalize_panda(plant, scene_graph, handles)
    # the URDF's own visuals (COLLADA) are not drawn by VTK; keep them out of the perception role
    src = plant.get_source_id()
    for body in handles.bodies:
        for gid in plant.GetVisualGeometriesForBody(body):
            if not inspector.GetName(gid).split("::")[-1].startswith("arm_") and \
                    inspector.GetPerceptionProperties(gid) is not None:
                scene_graph.RemoveRole(src, gid, Role.kPerception)
    return plant, scene_graph, panda


def set_arm(diagram, plant, panda, context, q_arm) -> None:
    """Pose the arm at ``q_arm`` (7 rad; fingers at the description's opening) in the root ``context``."""
    panda.set_positions(plant.GetMyMutableContextFromRoot(context), check_q_arm(q_arm))


@functools.lru_cache(maxsize=1)
def _arm_only():
    """(diagram, scene graph, plant, panda, context) of a render of the arm alone (cached)."""
    from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams
    from pydrake.systems.framework import DiagramBuilder

    from tbbf_planner.data.render_drake import _load_triton_first

    _load_triton_first()
    builder = DiagramBuilder()
    plant, sg, panda = add_arm(builder)
    sg.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    diagram = builder.Build()
    return diagram, sg, plant, panda, diagram.CreateDefaultContext()


def _render_arm(camera, X_WC: np.ndarray, q_arm, depth: bool):
    from pydrake.math import RigidTransform, RotationMatrix

    from tbbf_planner.data.render_drake import _cameras_for

    diagram, sg, plant, panda, ctx = _arm_only()
    set_arm(diagram, plant, panda, ctx, q_arm)
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(ctx))
    color_cam, depth_cam = _cameras_for(camera)
    X = np.asarray(X_WC, float)
    world, X_ = query.inspector().world_frame_id(), RigidTransform(RotationMatrix(X[:3, :3]), X[:3, 3])
    mask = np.array(query.RenderLabelImage(color_cam, world, X_).data, copy=False)[:, :, 0] == ROBOT_LABEL
    if not depth:
        return mask
    z = np.array(query.RenderDepthImage(depth_cam, world, X_).data, copy=True)[:, :, 0].astype(np.float32)
    return mask, np.where(mask & np.isfinite(z), z, np.inf).astype(np.float32)


def robot_label_image(camera, X_WC: np.ndarray, q_arm) -> np.ndarray:
    """bool (H, W): the pixels of ``camera`` (a :class:`tbbf_planner.camera.Camera`) at pose ``X_WC`` that
    the arm at ``q_arm`` covers, rendered from the robot model alone (no scene)."""
    return _render_arm(camera, X_WC, q_arm, depth=False)


def robot_depth_image(camera, X_WC: np.ndarray, q_arm) -> tuple[np.ndarray, np.ndarray]:
    """``(mask, depth)``: :func:`robot_label_image`'s mask and the arm's depth there (z in the camera frame,
    m, float32 (H, W); inf where the arm is not), rendered from the robot model alone (no scene)."""
    return _render_arm(camera, X_WC, q_arm, depth=True)
