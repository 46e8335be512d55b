"""An RGB-D image of a new scene from the calibrated camera, as a file: ``.npz`` (``format`` tbbf.scene_image).

Keys: ``rgb`` (uint8 H×W×3; or ``rgb_jpeg``, the JPEG bytes of it, for a small file: a real camera's
stream is often JPEG too), ``depth_mm`` (uint16 H×W, mm, 0 = no reading; optional), ``camera_json``
(:meth:`tbbf_planner.camera.Camera.to_dict`), ``X_WB`` (4×4), ``meta_json`` (free: lighting, seed, ...;
``robot_q``: the arm's 7 joint angles when the image was taken, as a real camera pipeline stamps them from
the joint encoders, which the perception's robot self-filter uses, :mod:`~tbbf_planner.perception.self_filter`)
and, for generated scenes only, ``true_scene_json``: the scene that was rendered, for evaluation.
Registration never reads ``true_scene_json``.

:func:`render_new_scene` renders a scene as a new-scene image: the lighting changed from the
demonstration's (another light direction, brightness and colour temperature), sensor noise and the depth
sensor model of :mod:`tbbf_planner.data.depth_sensor`, by :data:`~tbbf_planner.data.render_drake.DEFAULT_RENDERER`
unless another is named; Drake's image shows the arm at its home configuration (the description's
``q_nominal``) unless another is given. :func:`render_problem_new_scene` does it for a
problem file with a generated demonstration (its ``new_poses`` or ``new_scene`` applied to the
demonstration's scene).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.camera import Camera
from tbbf_planner.errors import ValidationError
from tbbf_planner.io import atomic_write_bytes

__all__ = ["SCENE_IMAGE_FORMAT", "SceneImage", "render_new_scene", "render_problem_new_scene", "render_with",
           "rerender_demo_image", "NEW_LIGHTING"]

SCENE_IMAGE_FORMAT = "tbbf.scene_image"


@dataclass(frozen=True, eq=False)
class SceneImage:
    """An RGB-D image and the camera that took it (module docstring)."""

    rgb: np.ndarray
    depth: np.ndarray | None
    camera: Camera
    X_WB: np.ndarray = field(default_factory=lambda: np.eye(4))
    meta: dict[str, Any] = field(default_factory=dict)
    true_scene: dict[str, Any] | None = None
    source: str | None = None

    def save(self, path: str | Path, *, overwrite: bool = True, jpeg_quality: int | None = None) -> Path:
        """Write the ``.npz``; with ``jpeg_quality`` (1-100) the colour image is stored as JPEG bytes
        (``rgb_jpeg``: lossy, about an eighth of the size), else losslessly (``rgb``)."""
        from tbbf_planner.data.depth_sensor import depth_to_mm

        arrays = {"format": np.array(SCENE_IMAGE_FORMAT),
                  "camera_json": np.array(json.dumps(self.camera.to_dict())), "X_WB": np.asarray(self.X_WB),
                  "meta_json": np.array(json.dumps(self.meta, sort_keys=True))}
        if jpeg_quality is None:
            arrays["rgb"] = self.rgb
        else:
            import cv2

            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(self.rgb[:, :, ::-1]),
                                   [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            if not ok:
                raise ValidationError("the image cannot be JPEG-encoded", file=path, field="rgb",
                                      expected="an H×W×3 uint8 image")
            arrays["rgb_jpeg"] = np.asarray(buf, dtype=np.uint8).ravel()
        if self.depth is not None:
            arrays["depth_mm"] = depth_to_mm(self.depth)
        if self.true_scene is not None:
            arrays["true_scene_json"] = np.array(json.dumps(self.true_scene, sort_keys=True))
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path, *, camera: Camera | None = None) -> SceneImage:
        """Load a ``.npz`` scene image; ``camera`` is used when the file names none (or for a PNG)."""
        from tbbf_planner.data.depth_sensor import depth_from_mm

        path = Path(path)
        if not path.exists():
            raise ValidationError("no such file", file=path, expected="a new-scene image (.npz)")
        if path.suffix.lower() == ".png":
            return cls._load_png(path, camera)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is one user error
            raise ValidationError(f"cannot read as .npz ({exc})", file=path, expected="a new-scene image .npz") from None
        if "rgb" not in data and "rgb_jpeg" in data:
            data["rgb"] = _decode_jpeg(data["rgb_jpeg"], path)
        if "rgb" not in data:
            raise ValidationError("missing array 'rgb'", file=path, field="rgb",
                                  expected="keys rgb, depth_mm, camera_json (a tbbf.scene_image .npz)")
        if "camera_json" in data:
            try:
                camera = Camera.from_dict(json.loads(str(data["camera_json"])))
            except ValidationError as exc:
                raise ValidationError(exc.message, file=path, field=f"camera_json.{exc.field}",
                                      expected=exc.expected) from None
        if camera is None:
            raise ValidationError("no camera", file=path, field="camera_json", expected="the calibrated camera")
        depth = depth_from_mm(data["depth_mm"]) if "depth_mm" in data else None
        true = json.loads(str(data["true_scene_json"])) if "true_scene_json" in data else None
        meta = json.loads(str(data["meta_json"])) if "meta_json" in data else {}
        X_WB = np.asarray(data.get("X_WB", np.eye(4)), dtype=np.float64)
        return cls(data["rgb"], depth, camera, X_WB, meta, true, str(path))

    @classmethod
    def _load_png(cls, path: Path, camera: Camera | None) -> SceneImage:
        """An RGB PNG, with ``<stem>_depth.png`` (16-bit mm) beside it when there is one."""
        import cv2

        from tbbf_planner.data.depth_sensor import depth_from_mm

        if camera is None:
            raise ValidationError("a PNG carries no camera", file=path, expected="the demonstration's camera")
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValidationError("cannot read as an image", file=path, expected="an RGB PNG")
        dpath = path.with_name(path.stem + "_depth.png")
        depth = None
        if dpath.exists():
            raw = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                raise ValidationError("not a 16-bit one-channel depth PNG", file=dpath, field="depth",
                                      expected="uint16 depth in mm")
            depth = depth_from_mm(raw)
        return cls(np.ascontiguousarray(bgr[:, :, ::-1]), depth, camera, np.eye(4), {}, None, str(path))


def _decode_jpeg(raw: np.ndarray, path: Path) -> np.ndarray:
    import cv2

    bgr = cv2.imdecode(np.asarray(raw, dtype=np.uint8).ravel(), cv2.IMREAD_COLOR) if raw.size else None
    if bgr is None:
        raise ValidationError("rgb_jpeg is not a JPEG image", file=path, field="rgb_jpeg",
                              expected="the JPEG bytes of the colour image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


#: The new scenes' base light: from the other side of the table, dimmer, harder shadows.
NEW_LIGHTING = {"direction_W": (-0.3, -0.45, 1.0), "brightness": 0.9, "shadow_strength": 0.55}


def render_new_scene(scene, rng: np.random.Generator, *, lighting=None, depth: bool = True,
                     renderer: str | None = None, robot_q=None) -> SceneImage:
    """Render ``scene`` (a :class:`tbbf_planner.scene.Scene`) as a new-scene image (module docstring), by
    Drake's ``RenderEngineVtk`` (``renderer="drake"``, :func:`tbbf_planner.data.render_drake.render_drake`,
    with the arm at ``robot_q``, default the home configuration) or the project's ray caster
    (``"raycast"``, :func:`tbbf_planner.data.render.render`, no arm); None: the default renderer. The
    image's ``meta["robot_q"]`` records the arm's configuration when the arm is in the image."""
    from tbbf_planner.data.depth_sensor import simulate_depth_sensor
    from tbbf_planner.data.render import Lighting
    from tbbf_planner.data.render_drake import DEFAULT_RENDERER

    renderer = DEFAULT_RENDERER if renderer is None else renderer
    light = lighting or Lighting.random(rng, Lighting(**NEW_LIGHTING))
    q = None
    if renderer == "drake":
        from tbbf_planner.data.render_robot import check_q_arm
        from tbbf_planner.robot.description import load_description

        q = check_q_arm(load_description().q_nominal if robot_q is None else robot_q)
    shot = render_with(renderer, scene, rng=rng, lighting=light, robot_q=q)
    d = simulate_depth_sensor(shot.depth, rng) if depth else None
    meta = {"lighting": {"direction_W": list(light.direction_W), "brightness": light.brightness,
                         "color": list(light.color), "shadow_strength": light.shadow_strength},
            "renderer": renderer}
    if shot.robot_mask is not None:
        meta["robot_q"] = [float(v) for v in q]
    return SceneImage(shot.rgb, d, scene.camera, scene.X_WB, meta, scene.to_dict())


def render_with(renderer: str | None, scene, **kw):
    """:func:`tbbf_planner.data.render_drake.render_with` (``renderer`` None: the default renderer)."""
    from tbbf_planner.data.render_drake import render_with as _render_with

    return _render_with(renderer, scene, **kw)


def rerender_demo_image(demo, rng: np.random.Generator, renderer: str = "drake"):
    """``demo`` with its image and depth rendered again, from its scene before the task, by ``renderer``
    (the demonstration's own lighting drawn from ``rng``, as the generator draws it): the same
    demonstration seen by another camera pipeline; Drake's image shows the arm at the demonstration's
    first state (``meta["image_robot_q"]``), the ray caster's none (the key is dropped)."""
    import dataclasses

    from tbbf_planner.data.depth_sensor import simulate_depth_sensor

    q = np.asarray(demo.states[0, :7], dtype=float) if renderer == "drake" else None
    shot = render_with(renderer, demo.scene_obj(), rng=rng, robot_q=q)
    meta = {k: v for k, v in demo.meta.items() if k != "image_robot_q"}
    meta["image_renderer"] = renderer
    if shot.robot_mask is not None:
        meta["image_robot_q"] = [float(v) for v in q]
    return dataclasses.replace(demo, image=shot.rgb, depth=simulate_depth_sensor(shot.depth, rng), meta=meta)


def render_problem_new_scene(problem: str | Path, seed: int = 0):
    """(demonstration, new-scene image) of a problem file whose demonstration is generated or a file.

    The new scene is the demonstration's scene with the problem's ``new_poses`` applied (or its
    ``new_scene`` file), rendered by :func:`render_new_scene` with ``seed``."""
    from tbbf_planner.demo import Demonstration
    from tbbf_planner.scene import Scene
    from tbbf_planner.yaml_io import load_yaml

    path = Path(problem)
    raw = load_yaml(path)
    if not isinstance(raw, dict) or not isinstance(raw.get("demo"), dict):
        raise ValidationError("no demo mapping", file=path, field="demo", expected="demo: {generate: ...} or {file: ...}")
    spec = raw["demo"]
    if "generate" in spec:
        from tbbf_planner.data.generator import generate_demonstration

        g = dict(spec["generate"])
        demo = generate_demonstration(g["task"], g.get("scenario", "sim"), int(g.get("seed", 0)),
                                      index=int(g.get("index", 0)))
    elif "file" in spec:
        demo = Demonstration.load(path.parent / str(spec["file"]))
    else:
        raise ValidationError("demo has neither generate nor file", file=path, field="demo",
                              expected="demo: {generate: ...} or {file: ...}")
    if demo.scene is None:
        raise ValidationError("the demonstration has no scene", file=path, field="demo",
                              expected="a demonstration with its scene (to render the new layout)")
    scene = Scene.from_dict(demo.scene)
    if "new_scene" in raw:
        scene = Scene.load(path.parent / str(raw["new_scene"]))
    for name, v in (raw.get("new_poses") or {}).items():
        if name in scene.object_names:
            scene = scene.with_object_pose(name, float(v[0]), float(v[1]), float(v[2]))
    return demo, render_new_scene(scene, np.random.default_rng(np.random.SeedSequence([int(seed), 4099])))
