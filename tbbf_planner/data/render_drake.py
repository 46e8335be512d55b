"""A second renderer: Drake's ``RenderEngineVtk`` (VTK through EGL, headless) for a
:class:`tbbf_planner.scene.Scene`, with the same :class:`~tbbf_planner.data.render.RenderResult` as the
project's ray caster (:func:`tbbf_planner.data.render.render`).

Why a second one: perception is developed on the ray caster's images; a renderer it never saw (another
rasteriser, its own Phong shading and shadow maps, its own texture mapping of each face, no contact
shadows) stands in for the gap between rendering and a real camera (the perception benchmark's
``--renderer drake``). Drake's ``RenderEngineGl`` would be a third, but needs an X display, which these
machines do not have.

The scene is registered in a ``SceneGraph`` as anchored geometry: the table top (a box 2 cm thick, its
top at z = 0), the floor, and every primitive of every object (box or cylinder) with its texture, tinted
by the object's colour as the ray caster tints it, as a PNG ``("phong", "diffuse_map")`` and its object's
``("label", "id")``. One directional light comes from the :class:`~tbbf_planner.data.render.Lighting`
(plus its ambient share as the engine's exposure), with shadow maps on. Colour, depth (the camera's z,
m) and labels are rendered by the scene's own camera (intrinsics and ``X_WC``, OpenCV axes as Drake's
camera frame). Masks come from the label image; an object's top face is where its surface, from the
depth image's normals, faces up within 18 degrees. ``visible_fraction`` compares each object's visible
pixels with its silhouette rendered alone (on request: one more render per object).

Cost: about 0.7 s for a 640x480 scene of 7 objects on the shared 2-core build machine, most of it
building the engine and loading the textures (the render itself is about 50-70 ms). Needs pydrake with VTK (``drake`` is a core dependency) and EGL (Mesa's ``libegl1``).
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

__all__ = ["render_drake", "RENDERERS"]

#: the renderers the project's images may come from
RENDERERS = ("raycast", "drake")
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


def _build(scene: Scene, light: Lighting, only: int | None = None):
    """``(diagram, scene_graph, camera cores)`` of ``scene`` (only object ``only``, 1-based, if given)."""
    _load_triton_first()
    from pydrake.geometry import (Box, Cylinder, GeometryInstance, LightParameter, MakePhongIllustrationProperties,
                                  MakeRenderEngineVtk, PerceptionProperties, RenderEngineVtkParams, RenderLabel, Rgba,
                                  SceneGraph)
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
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
    return diagram, sg


def _shift(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (x, y, z)
    return X


def _cameras(scene: Scene):
    from pydrake.geometry import ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, RenderCameraCore
    from pydrake.math import RigidTransform
    from pydrake.systems.sensors import CameraInfo

    cam = scene.camera
    info = CameraInfo(cam.width_px, cam.height_px, cam.fx, cam.fy, cam.cx, cam.cy)
    core = RenderCameraCore("vtk", info, ClippingRange(0.01, 20.0), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(0.02, 19.0))


def _render_images(scene: Scene, light: Lighting, only: int | None = None, colour: bool = True):
    """``(rgb (H, W, 3) uint8 or None, depth (H, W) float32, labels (H, W) int32)``."""
    from pydrake.geometry import RenderLabel

    diagram, sg = _build(scene, light, only)
    ctx = diagram.CreateDefaultContext()
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(ctx))
    color_cam, depth_cam = _cameras(scene)
    X_WC = _rigid(scene.X_WC)
    world = query.inspector().world_frame_id()
    rgb = None
    if colour:
        img = query.RenderColorImage(color_cam, world, X_WC)
        rgb = np.array(img.data, copy=True)[:, :, :3]
    depth = np.array(query.RenderDepthImage(depth_cam, world, X_WC).data, copy=True)[:, :, 0].astype(np.float32)
    labels = np.array(query.RenderLabelImage(color_cam, world, X_WC).data, copy=True)[:, :, 0].astype(np.int32)
    labels[(labels < 0) | (labels > len(scene.objects)) | (labels == int(RenderLabel.kDontCare))] = 0
    return rgb, depth, labels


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
                 visibility: bool = False) -> RenderResult:
    """Render ``scene`` with Drake's ``RenderEngineVtk`` (module docstring); the arguments are
    :func:`tbbf_planner.data.render.render`'s (``visibility``: compute ``visible_fraction``, one more
    render per object, about 0.5 s each; otherwise it is NaN).

    Raises:
        ValidationError: not a Scene, bad noise or blur, or a lighting that is not a Lighting.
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
    try:
        rgb, depth, labels = _render_images(scene, lighting)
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
                        seconds=dt)
