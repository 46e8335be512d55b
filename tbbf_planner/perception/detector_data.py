"""Training data for the instance segmenter: domain-randomised table-top scenes in ultralytics' YOLO-seg layout.

``python -m tbbf_planner.perception.detector_data -o DIR --scenes N --seed S [--val-fraction F] [--novel M]``

Each scene (its own generator, seeded from ``S`` and the scene's number) is drawn as:

* camera: the default camera's eye jittered by up to ±6 cm (x, z) and ±8 cm (y), its target by ±5 cm, the
  focal length by ±5 %;
* table: one of the wood / floor-like textures (or any texture, one scene in five) under a random tint;
* 2..10 objects, each a box (45 %), a cylinder (30 %) or a sheet (a box 1..8 mm thin, 25 %) of random
  size, colour and texture (any of :data:`~tbbf_planner.textures.TEXTURE_NAMES`: textures recur between
  objects, as in real homes), at random non-overlapping positions on the visible part of the table
  (gaps from 0 to 3 cm, so objects touch); one scene in three adds 1..2 items of the clutter library;
* lighting: :meth:`~tbbf_planner.data.render.Lighting.random` about a random light direction,
  brightness 0.7..1.25, shadow strength 0.2..0.75; sensor noise 1..4 (0..255 units), blur 0.3..1.2 px.

**Novel objects excluded** (:func:`is_novel_shape`): a sampled box or cylinder whose kind equals that of an
object of a NOVEL task (:data:`~tbbf_planner.data.tasks.NOVEL_TASKS`) and whose every dimension lies
within :data:`NOVEL_MARGIN` (15 %) of that object's — box footprint sides compared sorted (a box turned by
a quarter turn is the same box), height separately; cylinder radius and height — is rejected and drawn
again; so is a clutter item any of whose primitives (a composite's parts included) the rule rejects (the
red mug's and the jam jar's bodies are within 15 % of the spoon-tilting task's mug: both are left out).

Labels: one class (``object``). Per object, its visible mask from the renderer's label image
(:attr:`~tbbf_planner.data.render.RenderResult.masks`), traced into polygons (``cv2.findContours``,
simplified by 0.7 px); a mask that occlusion splits into pieces gets one polygon joining them (each
piece's contour visited in turn, with a zero-width bridge), so the rasterised polygon is the mask. Masks
under :data:`MIN_AREA_PX` pixels are left out. Lines are ``0 x1 y1 x2 y2 ...`` with coordinates divided
by the image size.

``--novel M`` also writes ``images/novel`` and ``labels/novel``: ``M`` scenes per novel task and scenario
(:func:`~tbbf_planner.data.layouts.sample_layout`, the new-scene lighting of
:data:`~tbbf_planner.perception.scene_image.NEW_LIGHTING`), never used for training, for the model card's
held-out figures on unseen objects. The data yaml names ``train``, ``val`` and (with ``--novel``) ``test``
(the novel scenes: ``model.val(split="test")``). Only numpy at module level.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["NOVEL_MARGIN", "MIN_AREA_PX", "is_novel_shape", "clutter_pool", "random_scene", "mask_polygon", "label_lines",
           "write_dataset", "main"]

logger = logging.getLogger(__name__)

#: A sampled shape within this relative margin of a novel task's object, in every dimension, is rejected.
NOVEL_MARGIN = 0.15
#: px: object masks smaller than this are not labelled.
MIN_AREA_PX = 40
_TABLE_TEXTURES = ("wood", "wood_dark", "floor", "cardboard", "fabric", "plain", "brick_grey")


def _novel_shapes() -> list[tuple[str, tuple[float, ...]]]:
    from tbbf_planner.data.tasks import NOVEL_TASKS, get_task

    return [(o["shape"], tuple(o["size"])) for t in NOVEL_TASKS for o in get_task(t).objects]


def _dims(shape: str, size) -> tuple[float, ...]:
    """The dimensions compared: box (shorter side, longer side, height), cylinder (radius, height)."""
    if shape == "box":
        a, b = sorted(size[:2])
        return (a, b, size[2])
    return tuple(size)


def is_novel_shape(shape: str, size, margin: float = NOVEL_MARGIN) -> bool:
    """True if a ``shape`` ("box" / "cylinder") of ``size`` lies within ``margin`` of a novel task's object."""
    mine = _dims(shape, size)
    for kind, other in _novel_shapes():
        if kind != shape:
            continue
        ref = _dims(kind, other)
        if all(abs(m - r) <= margin * r for m, r in zip(mine, ref)):
            return True
    return False


def clutter_pool() -> list:
    """The clutter library's items none of whose primitives :func:`is_novel_shape` rejects."""
    from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY

    return [d for d in DISTRACTOR_LIBRARY if not any(is_novel_shape(p[0], p[1]) for p in d.primitives())]


def _random_spec(rng: np.random.Generator, name: str):
    from tbbf_planner.scene import ObjectSpec
    from tbbf_planner.textures import TEXTURE_NAMES

    while True:
        u = rng.random()
        if u < 0.45:
            shape, size = "box", (rng.uniform(0.025, 0.22), rng.uniform(0.025, 0.22), rng.uniform(0.012, 0.2))
        elif u < 0.75:
            shape, size = "cylinder", (rng.uniform(0.015, 0.13), rng.uniform(0.01, 0.2))
        else:
            shape, size = "box", (rng.uniform(0.04, 0.26), rng.uniform(0.04, 0.2), rng.uniform(0.001, 0.008))
        if not is_novel_shape(shape, size):
            break
    color = tuple(float(c) for c in rng.uniform(0.15, 1.0, 3))
    texture = str(TEXTURE_NAMES[int(rng.integers(len(TEXTURE_NAMES)))])
    return ObjectSpec(name, shape, tuple(float(s) for s in size), 0.1, color, texture)


def _random_camera(rng: np.random.Generator):
    from tbbf_planner.camera import Camera, look_at

    base = Camera.default()
    eye = np.array([1.15, 0.0, 0.85]) + rng.uniform([-0.06, -0.08, -0.06], [0.06, 0.08, 0.06])
    target = np.array([0.5, 0.0, 0.0]) + rng.uniform(-0.05, 0.05, 3) * np.array([1.0, 1.0, 0.0])
    f = base.fx * rng.uniform(0.95, 1.05)
    return replace(base, fx=f, fy=f, X_BC=look_at(eye, target))


def _place(specs, rng: np.random.Generator, camera) -> list:
    """Non-overlapping poses (footprint circles, gaps 0..3 cm) whose centres the camera sees; objects that
    find no place in 200 draws are dropped."""
    from tbbf_planner.camera import project_points
    from tbbf_planner.scene import SceneObject

    placed: list[tuple[float, float, float]] = []
    out = []
    X_CB = np.linalg.inv(camera.X_BC)
    for spec in sorted(specs, key=lambda s: -s.footprint_radius):
        r = spec.footprint_radius
        for _ in range(200):
            x, y = rng.uniform(0.2, 0.85), rng.uniform(-0.5, 0.5)
            gap = rng.uniform(0.0, 0.03)
            if any(math.hypot(x - px, y - py) < r + pr + gap for px, py, pr in placed):
                continue
            uv = project_points(camera.K, X_CB, np.array([[x, y, 0.0]]))[0]
            if not (20 <= uv[0] <= camera.width_px - 20 and 20 <= uv[1] <= camera.height_px - 20):
                continue
            placed.append((x, y, r))
            out.append(SceneObject(spec, float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
            break
    return out


def random_scene(rng: np.random.Generator):
    """(scene, lighting, noise_std, blur_sigma) of one domain-randomised scene (module docstring)."""
    from tbbf_planner.data.render import Lighting
    from tbbf_planner.scene import Scene, Table
    from tbbf_planner.textures import TEXTURE_NAMES

    camera = _random_camera(rng)
    tex = (str(TEXTURE_NAMES[int(rng.integers(len(TEXTURE_NAMES)))]) if rng.random() < 0.2
           else _TABLE_TEXTURES[int(rng.integers(len(_TABLE_TEXTURES)))])
    table = Table(color=tuple(float(c) for c in rng.uniform(0.6, 1.0, 3)), texture=tex)
    specs = [_random_spec(rng, f"obj{k}") for k in range(int(rng.integers(2, 11)))]
    if rng.random() < 1 / 3:
        pool = clutter_pool()
        for j in rng.choice(len(pool), size=int(rng.integers(1, 3)), replace=False):
            specs.append(pool[int(j)])
    objects = _place(specs, rng, camera)
    az, el = rng.uniform(-math.pi, math.pi), rng.uniform(0.7, 1.4)
    base = Lighting(direction_W=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
                    brightness=float(rng.uniform(0.7, 1.25)), shadow_strength=float(rng.uniform(0.2, 0.75)))
    light = Lighting.random(rng, base)
    return (Scene(table=table, objects=tuple(objects), camera=camera), light, float(rng.uniform(1.0, 4.0)),
            float(rng.uniform(0.3, 1.2)))


def mask_polygon(mask: np.ndarray, eps_px: float = 0.7) -> np.ndarray | None:
    """One polygon (N, 2) px, (x, y), that traces ``mask``: its pieces' outer contours joined in turn (the
    first point of each piece revisited on the way back); None for an empty mask."""
    import cv2

    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pieces = [cv2.approxPolyDP(c, eps_px, True).reshape(-1, 2) for c in contours if len(c) >= 3]
    pieces = [p for p in pieces if len(p) >= 3]
    if not pieces:
        return None
    pieces.sort(key=lambda p: -cv2.contourArea(p.astype(np.float32)))
    poly = pieces[0]
    for p in pieces[1:]:  # a zero-width bridge from the nearest vertex of what we have to the piece and back
        d = np.linalg.norm(poly[:, None, :].astype(float) - p[None, :, :].astype(float), axis=-1)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        piece = np.concatenate([p[j:], p[:j + 1]])
        poly = np.concatenate([poly[:i + 1], piece, poly[i:]])
    return poly.astype(np.float64)


def label_lines(masks: dict[str, np.ndarray], width: int, height: int) -> list[str]:
    """YOLO-seg label lines (class 0, normalised polygon) of the masks of at least :data:`MIN_AREA_PX` px."""
    lines = []
    for m in masks.values():
        if int(m.sum()) < MIN_AREA_PX:
            continue
        poly = mask_polygon(m)
        if poly is None:
            continue
        xy = np.clip(poly / np.array([width, height], float), 0.0, 1.0)
        lines.append("0 " + " ".join(f"{v:.5f}" for v in xy.ravel()))
    return lines


def _write(out: Path, split: str, stem: str, rgb: np.ndarray, masks: dict[str, np.ndarray]) -> int:
    import cv2

    (out / "images" / split).mkdir(parents=True, exist_ok=True)
    (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out / "images" / split / f"{stem}.png"), np.ascontiguousarray(rgb[:, :, ::-1])):
        raise ValidationError("cannot write the image", file=out / "images" / split / f"{stem}.png",
                              expected="a writable dataset folder")
    lines = label_lines(masks, rgb.shape[1], rgb.shape[0])
    (out / "labels" / split / f"{stem}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
    return len(lines)


def _novel_scenes(m: int, seed: int):
    """(name, rgb, masks) of ``m`` scenes per novel task and scenario, drawn as the benchmark draws them."""
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.render import Lighting, render
    from tbbf_planner.data.tasks import NOVEL_TASKS, get_task, task_objects
    from tbbf_planner.perception.scene_image import NEW_LIGHTING

    for t_i, task in enumerate(NOVEL_TASKS):
        objs = task_objects(get_task(task))
        for s_i, scen in enumerate(("sim", "com")):
            for i in range(m):
                rng = np.random.default_rng(np.random.SeedSequence([seed, 104729, t_i, s_i, i]))
                scene = sample_layout(objs, scen, rng)
                shot = render(scene, rng=rng, lighting=Lighting.random(rng, Lighting(**NEW_LIGHTING)),
                              with_depth=False)
                yield f"{task}_{scen}_{i:03d}", shot.rgb, shot.masks


def write_dataset(out: str | Path, scenes: int, seed: int, *, val_fraction: float = 0.15, novel: int = 0) -> dict:
    """Write ``scenes`` randomised scenes (the last ``val_fraction`` of them as ``val``) and, with ``novel``,
    the novel tasks' scenes; returns a summary (also written as ``summary.json``)."""
    from tbbf_planner.data.render import render

    if scenes < 2:
        raise ValidationError(f"{scenes} scenes", field="--scenes", expected="at least 2 (train and val)")
    if not 0.0 < val_fraction < 1.0:
        raise ValidationError(f"val fraction {val_fraction}", field="--val-fraction", expected="a value in (0, 1)")
    out = Path(out)
    n_val = max(1, int(round(scenes * val_fraction)))
    counts = {"train": [0, 0], "val": [0, 0], "novel": [0, 0]}
    for i in range(scenes):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 7919, i]))
        scene, light, noise, blur = random_scene(rng)
        shot = render(scene, rng=rng, lighting=light, noise_std=noise, blur_sigma=blur, with_depth=False)
        split = "val" if i >= scenes - n_val else "train"
        counts[split][0] += 1
        counts[split][1] += _write(out, split, f"s{seed}_{i:05d}", shot.rgb, shot.masks)
    for name, rgb, masks in (_novel_scenes(novel, seed) if novel else ()):
        counts["novel"][0] += 1
        counts["novel"][1] += _write(out, "novel", name, rgb, masks)
    lines = [f"path: {out.resolve()}", "train: images/train", "val: images/val"]
    if novel:
        lines.append("test: images/novel")
    lines += ["names:", "  0: object", ""]
    (out / "data.yaml").write_text("\n".join(lines))
    summary = {"scenes": scenes, "seed": seed, "val_fraction": val_fraction, "novel_per_task_scenario": novel,
               "novel_margin": NOVEL_MARGIN, "images_instances": counts}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tbbf_planner.perception.detector_data", description=__doc__.split("\n")[0])
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--scenes", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-fraction", type=float, default=0.15)
    p.add_argument("--novel", type=int, default=0, metavar="M", help="novel-task scenes per task and scenario")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    s = write_dataset(a.output, a.scenes, a.seed, val_fraction=a.val_fraction, novel=a.novel)
    print(json.dumps(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
