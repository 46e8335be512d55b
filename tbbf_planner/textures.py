"""Named surface textures built from photographs bundled inside scikit-image.

The synthetic scenes need real visual texture: the registration stage finds objects again with SIFT +
FLANN + RANSAC, which needs corners and blobs to match. Every texture here is a crop (optionally tinted,
stretched or tiled) of an image that ships *inside* the scikit-image wheel, under
``skimage/data/`` — nothing is fetched at run time (the network is closed on the build machines, and
``skimage.data`` fetches some of its images with pooch; those are not used).

Bundled images used (file in ``skimage/data``):
``astronaut.png``, ``brick.png``, ``camera.png``, ``chelsea.png``, ``coffee.png``, ``coins.png``,
``grass.png``, ``gravel.png``, ``hubble_deep_field.jpg``, ``ihc.png``, ``moon.png``, ``page.png``,
``text.png``, ``rocket.jpg``, ``retina.jpg``, ``motorcycle_left.png``.
(Images that ``skimage.data`` downloads on demand — ``eagle``, ``skin``, ``lily``, ``brain``, ``kidney``,
``cells3d`` and others — are deliberately not used.)

Public API:

* :data:`TEXTURE_NAMES` — every valid texture name (a tuple of str).
* :func:`get_texture` — ``get_texture(name, size_px) -> uint8 (h, w, 3)`` RGB, cached and read-only.

Each photo-based texture is a distinct crop, so two objects with different texture names look different and
match only themselves. Textures are asymmetric (no mirror or rotational symmetry), so a matcher can recover
the in-plane rotation (yaw) of a textured top face.

Only numpy is imported at module import time; OpenCV is imported on first use, so ``tbbf_planner.scene``
can validate texture names without paying for cv2.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ValidationError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Recipe:
    """How to make one texture from one bundled image.

    ``crop`` is (y0, y1, x0, x1) as fractions of the source image; ``stretch`` = (sy, sx) resizes the crop
    by these factors (sx > sy stretches features horizontally into streaks, e.g. wood grain); ``tint`` is
    None (keep the photo's colours) or a pair of RGB colours (dark, light) a grey level is mapped between;
    ``gain``/``bias`` adjust contrast as ``out = gain * (in - mean) + mean + bias`` (in 0..255 units).
    """

    source: str
    crop: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)
    stretch: tuple[float, float] = (1.0, 1.0)
    tint: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    gain: float = 1.0
    bias: float = 0.0
    plain: bool = False


# Materials (for tables, floors and parts) and labels (distinct photo crops for distinct objects).
_RECIPES: dict[str, _Recipe] = {
    # --- materials -----------------------------------------------------------------------------
    "wood": _Recipe("gravel.png", (0.0, 1.0, 0.0, 0.05), stretch=(1.0, 20.0),
                    tint=((115, 70, 38), (205, 150, 95)), gain=0.8),
    "wood_dark": _Recipe("gravel.png", (0.0, 1.0, 0.5, 0.55), stretch=(1.0, 20.0),
                         tint=((55, 32, 18), (140, 92, 58))),
    "floor": _Recipe("gravel.png", tint=((55, 58, 62), (150, 150, 145)), gain=0.8),
    "paper": _Recipe("page.png", tint=((60, 55, 50), (250, 246, 236))),
    "text": _Recipe("text.png", (0.0, 1.0, 0.0, 0.5), tint=((40, 40, 50), (245, 245, 240))),
    "brick": _Recipe("brick.png", tint=((70, 30, 22), (210, 120, 90))),
    "metal": _Recipe("gravel.png", (0.5, 1.0, 0.0, 0.1), stretch=(1.0, 10.0),
                     tint=((105, 110, 118), (225, 228, 234)), gain=1.2),
    "grass": _Recipe("grass.png", tint=((25, 60, 20), (150, 210, 90))),
    "gravel": _Recipe("gravel.png"),
    "cardboard": _Recipe("brick.png", (0.0, 0.5, 0.5, 1.0), stretch=(1.0, 3.0),
                         tint=((120, 85, 50), (205, 165, 115)), gain=0.7),
    "sponge": _Recipe("gravel.png", (0.0, 0.5, 0.0, 0.5), tint=((150, 120, 20), (250, 225, 90))),
    "fabric": _Recipe("grass.png", (0.5, 1.0, 0.5, 1.0), tint=((30, 40, 90), (120, 140, 210))),
    "plain": _Recipe("camera.png", plain=True),
    # --- photo labels (each a distinct, non-overlapping crop) ----------------------------------
    "astronaut": _Recipe("astronaut.png", (0.0, 0.6, 0.1, 0.6)),
    "astronaut_flag": _Recipe("astronaut.png", (0.0, 0.5, 0.62, 1.0)),
    "astronaut_suit": _Recipe("astronaut.png", (0.6, 1.0, 0.0, 0.6)),
    "coffee": _Recipe("coffee.png", (0.0, 1.0, 0.0, 0.67)),
    "coffee_saucer": _Recipe("coffee.png", (0.0, 1.0, 0.67, 1.0), gain=1.3),
    "chelsea": _Recipe("chelsea.png", (0.0, 1.0, 0.1, 0.77)),
    "rocket": _Recipe("rocket.jpg", (0.0, 1.0, 0.1, 0.77)),
    "hubble": _Recipe("hubble_deep_field.jpg", (0.0, 0.5, 0.0, 0.5), gain=1.4, bias=10.0),
    "hubble_b": _Recipe("hubble_deep_field.jpg", (0.5, 1.0, 0.5, 1.0), gain=1.4, bias=10.0),
    "ihc": _Recipe("ihc.png", (0.0, 0.5, 0.0, 0.5)),
    "ihc_b": _Recipe("ihc.png", (0.5, 1.0, 0.5, 1.0), gain=1.2),
    "retina": _Recipe("retina.jpg", (0.2, 0.7, 0.3, 0.8), gain=2.0),
    "motorcycle": _Recipe("motorcycle_left.png", (0.0, 1.0, 0.0, 0.5)),
    "motorcycle_b": _Recipe("motorcycle_left.png", (0.0, 1.0, 0.5, 1.0)),
    "coins": _Recipe("coins.png", (0.0, 1.0, 0.0, 0.5), tint=((60, 45, 15), (250, 215, 120))),
    "coins_silver": _Recipe("coins.png", (0.0, 1.0, 0.5, 1.0), tint=((35, 40, 48), (235, 238, 242))),
    "camera": _Recipe("camera.png", tint=((20, 20, 30), (235, 235, 225))),
    "moon": _Recipe("moon.png", tint=((40, 40, 45), (240, 235, 220)), gain=1.8),
    "text_note": _Recipe("text.png", (0.0, 1.0, 0.5, 1.0), tint=((20, 40, 140), (250, 235, 120))),
    "brick_grey": _Recipe("brick.png", (0.2, 0.9, 0.0, 0.7), tint=((45, 50, 55), (200, 205, 210))),
    "gravel_blue": _Recipe("gravel.png", (0.5, 1.0, 0.5, 1.0), tint=((20, 40, 80), (140, 190, 240))),
}

#: Every valid texture name, in a stable order.
TEXTURE_NAMES: tuple[str, ...] = tuple(_RECIPES)

#: Texture names that are materials (tables, floors, parts) rather than distinct photo labels.
MATERIAL_TEXTURES: tuple[str, ...] = (
    "wood", "wood_dark", "floor", "paper", "text", "brick", "metal", "grass", "gravel", "cardboard",
    "sponge", "fabric", "plain",
)


def _data_dir() -> Path:
    """The folder of images bundled in the installed scikit-image wheel."""
    import importlib.util

    spec = importlib.util.find_spec("skimage")
    if spec is None or spec.origin is None:  # pragma: no cover - scikit-image is a hard dependency
        raise ValidationError("scikit-image is not installed", field="texture",
                              expected="the scikit-image package (its bundled images give the textures)")
    return Path(spec.origin).parent / "data"


@functools.lru_cache(maxsize=32)
def _source(file: str) -> np.ndarray:
    """Load a bundled image as float32 RGB (h, w, 3) in 0..255."""
    import cv2

    path = _data_dir() / file
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:  # pragma: no cover - depends on the installed wheel
        raise ValidationError(f"bundled image {path} could not be read", field="texture",
                              expected="an image shipped inside the scikit-image wheel")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32)


@functools.lru_cache(maxsize=64)
def _base(name: str) -> np.ndarray:
    """The full-resolution texture of ``name`` before fitting to a requested size (float32 RGB 0..255)."""
    import cv2

    r = _RECIPES[name]
    src = _source(r.source)
    h, w = src.shape[:2]
    y0, y1, x0, x1 = r.crop
    img = src[int(round(y0 * h)):int(round(y1 * h)), int(round(x0 * w)):int(round(x1 * w))]
    if r.stretch != (1.0, 1.0):
        sy, sx = r.stretch
        img = cv2.resize(img, (max(1, int(round(img.shape[1] * sx))), max(1, int(round(img.shape[0] * sy)))),
                         interpolation=cv2.INTER_CUBIC)
    if r.plain:
        # A near-uniform light grey with very faint low-frequency shading (matte ceramic / plastic).
        g = cv2.GaussianBlur(img.mean(axis=2), (0, 0), 25.0)
        g = 215.0 + 0.08 * (g - g.mean())
        img = np.repeat(g[..., None], 3, axis=2)
    elif r.tint is not None:
        g = img.mean(axis=2)
        g = (g - g.min()) / max(1e-6, float(g.max() - g.min()))
        dark = np.asarray(r.tint[0], np.float32)
        light = np.asarray(r.tint[1], np.float32)
        img = dark + g[..., None] * (light - dark)
    if r.gain != 1.0 or r.bias != 0.0:
        m = img.mean(axis=(0, 1), keepdims=True)
        img = r.gain * (img - m) + m + r.bias
    return np.clip(img, 0.0, 255.0).astype(np.float32)


def _normalise_size(size_px: int | tuple[int, int]) -> tuple[int, int]:
    if isinstance(size_px, (int, np.integer)) and not isinstance(size_px, bool):
        h = w = int(size_px)
    else:
        try:
            h, w = (int(v) for v in size_px)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ValidationError(f"texture size {size_px!r} is not an int or an (h, w) pair",
                                  field="size_px", expected="a positive int or (height_px, width_px)") from None
    if not (1 <= h <= 4096 and 1 <= w <= 4096):
        raise ValidationError(f"texture size {(h, w)} out of range", field="size_px",
                              expected="1..4096 pixels per side")
    return h, w


def get_texture(name: str, size_px: int | tuple[int, int]) -> np.ndarray:
    """Return texture ``name`` as an RGB image of the requested size.

    Args:
        name: one of :data:`TEXTURE_NAMES`.
        size_px: an int (square) or ``(height_px, width_px)``.

    Returns:
        uint8 array, shape (h, w, 3), RGB, read-only (cached: copy before writing). The source crop is
        centre-cropped to the requested aspect ratio (never distorted) and then resized.

    Raises:
        ValidationError: unknown name or bad size.
    """
    if name not in _RECIPES:
        raise ValidationError(f"unknown texture {name!r}", field="texture",
                              expected=f"one of {', '.join(TEXTURE_NAMES)}")
    h, w = _normalise_size(size_px)
    return _fitted(name, h, w)


@functools.lru_cache(maxsize=512)
def _fitted(name: str, h: int, w: int) -> np.ndarray:
    import cv2

    base = _base(name)
    bh, bw = base.shape[:2]
    aspect = w / h
    if bw / bh > aspect:  # too wide: crop columns
        cw = max(1, int(round(bh * aspect)))
        c0 = (bw - cw) // 2
        crop = base[:, c0:c0 + cw]
    else:
        ch = max(1, int(round(bw / aspect)))
        r0 = (bh - ch) // 2
        crop = base[r0:r0 + ch, :]
    interp = cv2.INTER_AREA if crop.shape[0] > h else cv2.INTER_CUBIC
    out = cv2.resize(crop, (w, h), interpolation=interp)
    out = np.clip(out, 0, 255).astype(np.uint8)
    out.setflags(write=False)
    logger.debug("texture %s built at %dx%d", name, w, h)
    return out
