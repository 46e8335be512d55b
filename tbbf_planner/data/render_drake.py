"""The project's primary renderer: Drake's ``RenderEngineVtk`` (VTK through EGL, headless) for a
:class:`tbbf_planner.scene.Scene`, with the Panda in view, and the same
:class:`~tbbf_planner.data.render.RenderResult` as the project's ray caster (:func:`tbbf_planner.data.render.render`).

:data:`DEFAULT_RENDERER` names the renderer of the generated demonstration images
(:mod:`tbbf_planner.data.generator`) and new-scene images
(:func:`tbbf_planner.perception.scene_image.render_new_scene`): ``"drake"``; ``"raycast"`` (the ray
caster, which draws no arm) stays selectable everywhere (:func:`render_with`) and is the second
renderer the perception is evaluated on: another rasteriser, its own shading, shadows and texture
mapping, no arm, standing in for the gap between rendering and a real camera (the perception
benchmark's ``--renderer raycast``). Drake's ``RenderEngineGl`` would be a third, but needs an X
display, which these machines do not have.

The scene is registered in a ``SceneGraph`` as anchored geometry: the table top (a box 2 cm thick, its
top at z = 0), the floor, and every primitive of every object (box or cylinder) with its texture, tinted
by the object's colour as the ray caster tints it, as a PNG ``("phong", "diffuse_map")`` and its object's
``("label", "id")``. With joint angles (``robot_q``) the Panda is added from the project's robot
description (:mod:`tbbf_planner.data.render_robot`): it hides what lies behind it, casts its shadow, and
its pixels are the result's ``robot_mask`` (label :data:`~tbbf_planner.data.render_robot.ROBOT_LABEL`,
0 in ``labels``). One directional light comes from the :class:`~tbbf_planner.data.render.Lighting`
(plus its ambient share as a fill light from the camera's side), with shadow maps on. Colour (rendered
at :data:`SUPERSAMPLE` times the resolution and averaged down, as a camera pixel integrates its area),
depth (the camera's z, m) and labels are rendered by the scene's own camera (intrinsics and ``X_WC``,
OpenCV axes as Drake's camera frame). Masks come from the label image; an object's top face is where
its surface, from the depth image's normals, faces up within 18 degrees. ``visible_fraction`` compares
each object's visible pixels with its silhouette rendered alone (on request: one more render per object).

Cost: about 0.6 s of CPU for a 640x480 scene of 7 objects (0.75 s with the arm) on the shared 2-core
build machine, most of it building the engine, parsing the robot and loading the textures. Needs pydrake
with VTK (``drake`` is a core dependency) and EGL (Mesa's ``libegl1``).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from tbbf_planner.data.render import Lighting, RenderResult
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import Scene
from tbbf_planner.textures import get_texture

logger = logging.getLogger(__name__)

__all__ = ["render_drake", "render_with", "RENDERERS", "DEFAULT_RENDERER"]

#: the renderers the project's images may come from
RENDERERS = ("raycast", "drake")
#: the renderer of the generated demonstration and new-scene images unless one is named ("raycast" for
#: the old ray caster, which then draws no arm)
DEFAULT_RENDERER = "drake"
#: the colour image is rendered at this many times the camera's resolution and averaged down: the engine
#: samples textures at pixel centres (no mipmaps), so a fine print seen at a distance would alias into
#: patterns that change with the view; a real camera's pixel integrates the light over its area
SUPERSAMPLE = 2
#: cos of the largest tilt of a surface that counts as facing up (the ray caster's 18 degrees)
_UP_COS = math.cos(math.radians(18.0))
_TEX_DIR: Path | None = None


def _texture_png(name: str, color, size_px: int = 256) -> str:
    """The path of a PNG of texture ``name`` tinted by ``color`` (as the ray caster tints), cached."""
    import cv2

    global _TEX_DIR
    if _TEX_DIR is None:  # content-addressed, so processes share it
        _TEX_DIR = Path(tempfile.gettempdir()) / f"tbbf_planner_textures_{os.getuid() if hasattr(os, 'getuid') else 0}"
        _TEX_DIR.mkdir(parents=True, exist_ok=True)
    tint = 0.4 + 0.6 * np.asarray(color, np.float64)
    key = hashlib.sha1(repr((name, size_px, tint.round(4).tolist())).encode()).hexdigest()[:16]
    path = _TEX_DIR / f"{name}_{key}.png"
    if not path.is_file():
        tex = np.asarray(get_texture(name, size_px), np.float64) * tint
        _, png = cv2.imencode(".png", np.clip(tex + 0.5, 0, 255).astype(np.uint8)[:, :, ::-1])
        from tbbf_planner.io import atomic_write_bytes

        atomic_write_bytes(path, png.tobytes(), overwrite=True)
    return str(path)


def _rigid(X: np.ndarray):
    from pydrake.math import RigidTransform, RotationMatrix

    return RigidTransform(RotationMatrix(np.asarray(X[:3, :3], float)), np.asarray(X[:3, 3], float))


_TRITON_CHECKED = False


def _load_triton_first() -> None:
    """Import Triton, if it is installed, before VTK's OpenGL is loaded.

    Triton (installed with the CUDA builds of torch) carries its own LLVM; imported after VTK has loaded
    the OpenGL driver (Mesa's llvmpipe, which loads the system's LLVM), it crashes the process with a
    segmentation fault, and torch imports it lazily (``torch._dynamo``, on a first optimiser) long after
    a render. Imported first, both work."""
    global _TRITON_CHECKED
    if _TRITON_CHECKED:
        return
    _TRITON_CHECKED = True
    import importlib.util

    if importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401 - loaded for its side effect (its LLVM first)
    except Exception as exc:  # noqa: BLE001 - a Triton that cannot load is not this renderer's concern
        logger.debug("triton could not be imported before the renderer (%s)", exc)


def _build(scene: Scene, light: Lighting, only: int | None = None, robot_q=None):
    """``(diagram, scene_graph, context)`` of ``scene`` (only object ``only``, 1-based, if given), with the
    Panda at ``robot_q`` (7 rad) when given (:mod:`tbbf_planner.data.render_robot`).

    Long: one registration of the lights, the table, the floor and every primitive, each with its
    texture and label."""
    _load_triton_first()
    from pydrake.geometry import (Box, Cylinder, GeometryInstance, LightParameter, MakePhongIllustrationProperties,
                                  MakeRenderEngineVtk, PerceptionProperties, RenderEngineVtkParams, RenderLabel, Rgba,
                                  SceneGraph)
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    arm = None
    if robot_q is not None:
        from tbbf_planner.data.render_robot import add_arm

        plant, sg, panda = add_arm(builder)
        arm = (plant, panda, robot_q)
    else:
        sg = builder.AddSystem(SceneGraph())
    c = np.asarray(light.color, float) * light.brightness
    l_W = light.l_W
    params = RenderEngineVtkParams()
    rgba = Rgba(*np.clip(c / max(1.0, float(c.max())), 0, 1), 1.0)
    gain = float(max(1.0, float(c.max())))
    # the sun-like light, and the ambient share as a soft fill from above the camera (no shadows of its own
    # worth the name: it comes from where the camera looks)
    fill = np.asarray(scene.X_WC[:3, 2], float)
    params.lights = [LightParameter(type="directional", color=rgba, direction=(-l_W).tolist(),
                                    intensity=1.5 * gain * float(light.diffuse), frame="world"),
                     LightParameter(type="directional", color=rgba, direction=fill.tolist(),
                                    intensity=1.5 * gain * float(light.ambient), frame="world")]
    params.cast_shadows = True
    params.shadow_map_size = 1024
    params.default_clear_color = np.array([0.5, 0.5, 0.5])
    sg.AddRenderer("vtk", MakeRenderEngineVtk(params))
    src = sg.RegisterSource("tbbf_scene")

    def add(shape, X_W, name, tex_name, color, label, tex_px=256):
        g = GeometryInstance(_rigid(X_W), shape, name)
        props = PerceptionProperties()
        props.AddProperty("phong", "diffuse", Rgba(1.0, 1.0, 1.0, 1.0))
        props.AddProperty("phong", "diffuse_map", _texture_png(tex_name, color, tex_px))
        props.AddProperty("label", "id", label)
        g.set_perception_properties(props)
        g.set_illustration_properties(MakePhongIllustrationProperties([1.0, 1.0, 1.0, 1.0]))
        sg.RegisterAnchoredGeometry(src, g)

    table = scene.table
    if only is None:
        lx, wy = table.size
        X = np.eye(4)
        X[:3, 3] = (*table.center_xy, -0.01)
        add(Box(lx, wy, 0.02), X, "table", table.texture, table.color, RenderLabel.kDontCare, 1024)
        Xf = np.eye(4)
        Xf[:3, 3] = (*table.center_xy, -table.height_below - 0.005)
        add(Box(20.0, 20.0, 0.01), Xf, "floor", table.floor_texture, (1.0, 1.0, 1.0), RenderLabel.kDontCare, 1024)
    for k, obj in enumerate(scene.objects, start=1):
        if only is not None and k != only:
            continue
        for i, (shape, size, X_OP, color, texture) in enumerate(obj.spec.primitives()):
            X_WP = obj.X_WO @ X_OP
            if shape == "box":
                geom = Box(*size)
                X_WP = X_WP @ _shift(0.0, 0.0, size[2] / 2)  # primitives stand on their frame's xy plane
            else:
                geom = Cylinder(size[0], size[1])
                X_WP = X_WP @ _shift(0.0, 0.0, size[1] / 2)
            add(geom, X_WP, f"{obj.name}_{i}", texture, color, RenderLabel(k))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    if arm is not None:
        from tbbf_planner.data.render_robot import set_arm

        set_arm(diagram, arm[0], arm[1], ctx, arm[2])
    return diagram, sg, ctx


def _shift(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (x, y, z)
    return X


def _cameras_for(cam, scale: int = 1):
    """(colour camera, depth camera) of Drake for ``cam`` (a :class:`tbbf_planner.camera.Camera`); with
    ``scale`` > 1 the same view at ``scale`` times the resolution (pixel (u, v) of ``cam`` covers the
    ``scale`` x ``scale`` block of pixels from (scale u, scale v)). Pixel centres as the project's camera
    model has them (a test checks the projection of a link's origin and the objects' outlines)."""
    from pydrake.geometry import ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, RenderCameraCore
    from pydrake.math import RigidTransform
    from pydrake.systems.sensors import CameraInfo

    # the project's intrinsics put pixel (u, v)'s centre at (u, v) (OpenCV's convention); Drake's at
    # (u + 0.5, v + 0.5): its principal point is the project's plus half a pixel (then scaled)
    k = int(scale)
    info = CameraInfo(cam.width_px * k, cam.height_px * k, cam.fx * k, cam.fy * k, (cam.cx + 0.5) * k,
                      (cam.cy + 0.5) * k)
    core = RenderCameraCore("vtk", info, ClippingRange(0.01, 20.0), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(0.02, 19.0))


def _render_images(scene: Scene, light: Lighting, only: int | None = None, colour: bool = True, robot_q=None):
    """``(rgb (H, W, 3) uint8 or None, depth (H, W) float32, labels (H, W) int32, robot (H, W) bool)``:
    labels 0 where no object is (table, floor, the arm)."""
    from pydrake.geometry import RenderLabel

    from tbbf_planner.data.render_robot import ROBOT_LABEL

    diagram, sg, ctx = _build(scene, light, only, robot_q)
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(ctx))
    color_cam, depth_cam = _cameras_for(scene.camera)
    X_WC = _rigid(scene.X_WC)
    world = query.inspector().world_frame_id()
    rgb = None
    if colour:  # supersampled, then each pixel the mean of its block (a camera pixel integrates its area)
        import cv2

        img = query.RenderColorImage(_cameras_for(scene.camera, SUPERSAMPLE)[0], world, X_WC)
        hi = np.array(img.data, copy=False)[:, :, :3].astype(np.float32)
        cam = scene.camera
        rgb = np.clip(cv2.resize(hi, (cam.width_px, cam.height_px), interpolation=cv2.INTER_AREA) + 0.5, 0,
                      255).astype(np.uint8)
    depth = np.array(query.RenderDepthImage(depth_cam, world, X_WC).data, copy=True)[:, :, 0].astype(np.float32)
    labels = np.array(query.RenderLabelImage(color_cam, world, X_WC).data, copy=True)[:, :, 0].astype(np.int32)
    robot = labels == ROBOT_LABEL
    labels[(labels < 0) | (labels > len(scene.objects)) | (labels == int(RenderLabel.kDontCare))] = 0
    return rgb, depth, labels, robot


def _up_mask(scene: Scene, depth: np.ndarray) -> np.ndarray:
    """Pixels whose surface (normals from the depth image's neighbours, in W) faces up within 18 degrees."""
    cam = scene.camera
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    z = np.where(np.isfinite(depth), depth, np.nan).astype(np.float64)
    P = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=-1)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n_C = np.cross(du, dv)
    norm = np.linalg.norm(n_C, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n_C = n_C / norm
    n_W = n_C @ np.asarray(scene.X_WC[:3, :3]).T
    up = np.abs(n_W[..., 2]) > _UP_COS  # (the cross product's sign depends on the image axes)
    return np.nan_to_num(up, nan=False).astype(bool)


def render_drake(scene: Scene, *, rng: np.random.Generator | None = None, lighting: Lighting | None = None,
                 noise_std: float = 2.0, blur_sigma: float = 0.6, with_depth: bool = True,
                 visibility: bool = False, robot_q=None) -> RenderResult:
    """Render ``scene`` with Drake's ``RenderEngineVtk`` (module docstring); the arguments are
    :func:`tbbf_planner.data.render.render`'s (``visibility``: compute ``visible_fraction``, one more
    render per object, about 0.5 s each; otherwise it is NaN). With ``robot_q`` (7 joint angles, rad) the
    Panda stands in the scene at that configuration (base at ``scene.X_WB``): it hides what lies behind
    it, casts its shadow, and its pixels are ``RenderResult.robot_mask`` (label 0 in ``labels``; an
    object's ``visible_fraction`` counts it as an occluder).

    Raises:
        ValidationError: not a Scene, bad noise or blur, a lighting that is not a Lighting, a bad
            ``robot_q``, or a scene whose robot base is not at the world origin.
        ModelError: the render engine cannot start here (no EGL).
    """
    import cv2

    from tbbf_planner.errors import ModelError

    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        raise ValidationError(f"scene is {type(scene).__name__}", field="scene", expected="a tbbf_planner Scene")
    if not (math.isfinite(noise_std) and noise_std >= 0) or not (math.isfinite(blur_sigma) and blur_sigma >= 0):
        raise ValidationError(f"noise_std {noise_std!r}, blur_sigma {blur_sigma!r}", field="noise_std",
                              expected=">= 0 each")
    if lighting is None:
        lighting = Lighting.random(rng) if rng is not None else Lighting()
    elif not isinstance(lighting, Lighting):
        raise ValidationError(f"lighting is {type(lighting).__name__}", field="lighting", expected="a Lighting")
    if robot_q is not None:
        from tbbf_planner.data.render_robot import check_q_arm

        robot_q = check_q_arm(robot_q)
        if not np.allclose(np.asarray(scene.X_WB, float), np.eye(4), atol=1e-9):
            raise ValidationError("the scene's robot base is not at the world origin", field="X_WB",
                                  expected="W = B (the robot model welds its base at the identity)")
    try:
        rgb, depth, labels, robot = _render_images(scene, lighting, robot_q=robot_q)
    except RuntimeError as exc:  # VTK / EGL could not start
        raise ModelError(f"Drake's RenderEngineVtk could not render here: {exc}",
                         expected="pydrake with VTK and EGL (Mesa's libegl1)") from exc
    img = rgb.astype(np.float32)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if rng is not None and noise_std > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_std)
    rgb = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.inf).astype(np.float32)
    up = _up_mask(scene, depth)
    masks, top, boxes, visible = {}, {}, {}, {}
    for k, obj in enumerate(scene.objects, start=1):
        m = labels == k
        masks[obj.name], top[obj.name] = m, m & up
        n_vis = int(m.sum())
        if n_vis:
            cols, rows = np.flatnonzero(m.any(axis=0)), np.flatnonzero(m.any(axis=1))
            boxes[obj.name] = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        if visibility:
            n_sil = int((_render_images(scene, lighting, only=k, colour=False)[2] == k).sum())
            visible[obj.name] = n_vis / n_sil if n_sil else 0.0
        else:
            visible[obj.name] = math.nan
    dt = time.perf_counter() - t0
    logger.debug("Drake VTK rendered %d objects in %.1f ms", len(scene.objects), dt * 1e3)
    return RenderResult(rgb=rgb, masks=masks, top_masks=top, boxes_px=boxes, visible_fraction=visible,
                        labels=labels.astype(np.int16), depth=depth if with_depth else None, lighting=lighting,
                        seconds=dt, robot_mask=robot if robot_q is not None else None)


def render_with(renderer: str | None, scene: Scene, *, robot_q=None, **kw) -> RenderResult:
    """:class:`~tbbf_planner.data.render.RenderResult` of ``scene`` by ``renderer`` (``"raycast"``,
    ``"drake"``, or None for :data:`DEFAULT_RENDERER`; keyword arguments as
    :func:`tbbf_planner.data.render.render`'s). ``robot_q`` (7 rad) puts the arm in Drake's image; the ray
    caster draws no arm and ignores it (its ``robot_mask`` is None).

    Raises:
        ValidationError: an unknown renderer (field ``renderer``).
    """
    renderer = DEFAULT_RENDERER if renderer is None else renderer
    if renderer == "raycast":
        from tbbf_planner.data.render import render

        return render(scene, **kw)
    if renderer == "drake":
        return render_drake(scene, robot_q=robot_q, **kw)
    raise ValidationError(f"unknown renderer {renderer!r}", field="renderer", expected="one of " + ", ".join(RENDERERS))
