"""A fast OpenCV/numpy renderer for :class:`tbbf_planner.scene.Scene`.

Method: per-pixel ray casting with a z-buffer. For every primitive (box or cylinder; a composite object is
its parts) the pixels of its projected bounding rectangle are intersected analytically with the primitive
(slab test for boxes, quadric + caps for cylinders), in the primitive's own frame. That gives, per pixel,
the exact depth (so intersecting parts and mutual occlusion are right), the surface normal (Lambertian
shading) and surface coordinates, through which the object's texture is sampled with ``cv2.remap``.
Top faces carry the object's texture in the object frame, so the texture turns with the object's yaw;
side faces carry a softened version of it. The table top and the floor around it are planes, textured the
same way (cached per camera and table). Then soft contact shadows, lighting (brightness, colour
temperature, light direction), a slight optical blur and Gaussian sensor noise.

Outputs per object: visible mask (occlusion-aware), the up-facing part of it (top faces), bounding box and
the visible fraction of its silhouette; plus a label image and a depth image.

Speed: about 40 ms for a 640x480 image of 10 objects on one core of the 2-core build machine (first call
about 0.4 s more while textures are built and cached).

Conventions: pixel centres at integer (u, v); depth is the z coordinate in the camera frame C, m.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import Scene
from tbbf_planner.textures import get_texture

logger = logging.getLogger(__name__)

__all__ = ["Lighting", "RenderResult", "render"]

#: Texels per metre when textures are fitted to faces (the default camera sees about 460 px/m at 1 m).
TEXELS_PER_M = 1000.0
_MIN_TEX, _MAX_TEX = 32, 512
_TABLE_TEX = 1024


@dataclass(frozen=True)
class Lighting:
    """A directional light plus ambient light.

    Attributes:
        direction_W: direction *towards* the light in W (normalised on use).
        ambient, diffuse: intensities; a surface of normal n gets ``ambient + diffuse * max(0, n . l)``.
        color: per-channel RGB gain (colour temperature).
        brightness: overall gain.
        shadow_strength: 0..1, how much of the light a contact shadow removes.
    """

    direction_W: tuple[float, float, float] = (0.35, 0.25, 1.0)
    ambient: float = 0.42
    diffuse: float = 0.62
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    brightness: float = 1.0
    shadow_strength: float = 0.4

    def __post_init__(self) -> None:
        d = np.asarray(self.direction_W, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or d[2] <= 0.05 * np.linalg.norm(d):
            raise ValidationError(f"light direction {self.direction_W!r}", field="lighting.direction_W",
                                  expected="a finite 3-vector pointing up (towards a light above the table)")
        for f in ("ambient", "diffuse", "brightness"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValidationError(f"lighting {f} is {v!r}", field=f"lighting.{f}", expected=">= 0")
        if not 0.0 <= self.shadow_strength <= 1.0:
            raise ValidationError(f"shadow_strength is {self.shadow_strength!r}", field="lighting.shadow_strength",
                                  expected="a value in 0..1")
        if len(self.color) != 3 or not all(math.isfinite(c) and c >= 0 for c in self.color):
            raise ValidationError(f"lighting colour is {self.color!r}", field="lighting.color",
                                  expected="three gains >= 0")

    @property
    def l_W(self) -> np.ndarray:
        d = np.asarray(self.direction_W, dtype=np.float64)
        return d / np.linalg.norm(d)

    @classmethod
    def random(cls, rng: np.random.Generator, base: Lighting | None = None) -> Lighting:
        """``base`` (default :class:`Lighting`) with jittered direction, brightness and colour temperature."""
        b = base or cls()
        az = math.atan2(b.direction_W[1], b.direction_W[0]) + rng.uniform(-0.6, 0.6)
        el = float(np.clip(math.atan2(b.direction_W[2], math.hypot(b.direction_W[0], b.direction_W[1]))
                           + rng.uniform(-0.2, 0.2), 0.6, 1.5))
        tau = rng.uniform(-1.0, 1.0)  # warm (+) .. cold (-)
        return replace(
            b,
            direction_W=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
            ambient=float(b.ambient * rng.uniform(0.9, 1.1)),
            brightness=float(b.brightness * rng.uniform(0.85, 1.15)),
            color=(b.color[0] * (1 + 0.07 * tau), b.color[1], b.color[2] * (1 - 0.07 * tau)),
        )


@dataclass
class RenderResult:
    """A rendered image and its per-object annotations.

    Attributes:
        rgb: uint8 (H, W, 3) RGB.
        masks: object name -> bool (H, W), the object's visible pixels (occlusion-aware; masks of different
            objects never overlap). Every object of the scene has an entry (possibly all False).
        top_masks: object name -> bool (H, W), the part of ``masks`` whose surface faces up (normal within
            18 deg of +z of W): the top faces, which carry the yaw-turning texture.
        boxes_px: object name -> (x0, y0, x1, y1) px, the mask's bounding box, x1/y1 exclusive; only for
            objects with at least one visible pixel.
        visible_fraction: object name -> visible pixels / pixels of its unoccluded silhouette (0..1).
        labels: int16 (H, W): 0 table/floor, k the k-th object of ``scene.objects`` (1-based).
        depth: float32 (H, W), z in the camera frame, m (None if not requested).
        lighting: the lighting used.
        seconds: wall time of the render, s.
        robot_mask: bool (H, W), the pixels of the robot arm when the renderer drew it (Drake's, with a
            joint configuration); None when no arm is in the image.
    """

    rgb: np.ndarray
    masks: dict[str, np.ndarray]
    top_masks: dict[str, np.ndarray]
    boxes_px: dict[str, tuple[int, int, int, int]]
    visible_fraction: dict[str, float]
    labels: np.ndarray
    depth: np.ndarray | None
    lighting: Lighting
    seconds: float = field(default=0.0)
    robot_mask: np.ndarray | None = field(default=None)


# ---------------------------------------------------------------------------------------------------------
# textures fitted to faces
# ---------------------------------------------------------------------------------------------------------


def _tex_px(length_m: float) -> int:
    n = int(round(length_m * TEXELS_PER_M / 16.0)) * 16
    return int(min(_MAX_TEX, max(_MIN_TEX, n)))


@functools.lru_cache(maxsize=256)
def _float_tex(name: str, h: int, w: int, soft: bool) -> np.ndarray:
    """Texture as float32 RGB 0..1; ``soft``: blurred, lower-contrast version for side faces."""
    import cv2

    t = get_texture(name, (h, w)).astype(np.float32) / 255.0
    if soft:
        t = cv2.GaussianBlur(t, (0, 0), 1.5)
        m = t.mean(axis=(0, 1), keepdims=True)
        t = m + 0.7 * (t - m)
    t.setflags(write=False)
    return t


def _remap(tex: np.ndarray, col: np.ndarray, row: np.ndarray, wrap: bool = False) -> np.ndarray:
    import cv2

    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE
    return cv2.remap(tex, col.astype(np.float32, copy=False), row.astype(np.float32, copy=False),
                     cv2.INTER_LINEAR, borderMode=border)


# ---------------------------------------------------------------------------------------------------------
# ray casting
# ---------------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray directions in C with z = 1: x per column (W,), y per row (H,), float32."""
    xs = ((np.arange(width, dtype=np.float64) - cx) / fx).astype(np.float32)
    ys = ((np.arange(height, dtype=np.float64) - cy) / fy).astype(np.float32)
    xs.setflags(write=False)
    ys.setflags(write=False)
    return xs, ys


def _rays_in(R_CP: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions (d_P = R_PC d_C) of the ROI's rays in P: three (h, w) float32 arrays."""
    X = xs[None, :]
    Y = ys[:, None]
    R = R_CP.astype(np.float32)
    # d_P[i] = sum_j R_CP[j, i] * d_C[j]
    return (R[0, 0] * X + R[1, 0] * Y + R[2, 0], R[0, 1] * X + R[1, 1] * Y + R[2, 1],
            R[0, 2] * X + R[1, 2] * Y + R[2, 2])


def _nonzero(d: np.ndarray) -> np.ndarray:
    return np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)


def _cast_box(size, o, d):
    """Ray/box hits. Returns (hit, t, face, q) with face 0..5 = -x, +x, -y, +y, -z, +z and q the hit in P."""
    sx, sy, sz = size
    lo = (-sx / 2, -sy / 2, 0.0)
    hi = (sx / 2, sy / 2, sz)
    tmins, tmaxs = [], []
    for a in range(3):
        inv = 1.0 / _nonzero(d[a])
        t1 = (lo[a] - o[a]) * inv
        t2 = (hi[a] - o[a]) * inv
        tmins.append(np.minimum(t1, t2))
        tmaxs.append(np.maximum(t1, t2))
    tmin = np.stack(tmins)
    tnear = tmin.max(axis=0)
    tfar = np.minimum(np.minimum(tmaxs[0], tmaxs[1]), tmaxs[2])
    hit = (tnear <= tfar) & (tnear > 1e-6)
    axis = tmin.argmax(axis=0)
    # entering through the low face when the ray runs towards +axis
    da = np.choose(axis, d)
    face = (2 * axis + (da < 0)).astype(np.int8)
    q = [o[a] + tnear * d[a] for a in range(3)]
    return hit, tnear, face, q


def _cast_cylinder(size, o, d):
    """Ray/cylinder hits. Returns (hit, t, part, q): part 0 side, 1 bottom cap (z = 0), 2 top cap (z = h)."""
    r, h = size
    ox, oy, oz = o
    dx, dy, dz = d
    a = dx * dx + dy * dy
    b = 2.0 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - r * r
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * np.maximum(a, 1e-12))
    z_side = oz + t_side * dz
    ok_side = (disc >= 0) & (a > 1e-12) & (z_side >= 0.0) & (z_side <= h) & (t_side > 1e-6)
    inv_dz = 1.0 / _nonzero(dz)
    t_top = (h - oz) * inv_dz
    t_bot = (0.0 - oz) * inv_dz
    r2 = r * r
    ok_top = (dz < 0) & (t_top > 1e-6) & ((ox + t_top * dx) ** 2 + (oy + t_top * dy) ** 2 <= r2)
    ok_bot = (dz > 0) & (t_bot > 1e-6) & ((ox + t_bot * dx) ** 2 + (oy + t_bot * dy) ** 2 <= r2)
    inf = np.float32(np.inf)
    cands = np.stack([np.where(ok_side, t_side, inf), np.where(ok_bot, t_bot, inf), np.where(ok_top, t_top, inf)])
    part = cands.argmin(axis=0).astype(np.int8)
    t = cands.min(axis=0)
    hit = np.isfinite(t)
    q = [ox + t * dx, oy + t * dy, oz + t * dz]
    return hit, t, part, q


def _primitive_corners(shape: str, size: tuple[float, ...]) -> np.ndarray:
    if shape == "box":
        sx, sy, sz = size
        g = np.meshgrid([-sx / 2, sx / 2], [-sy / 2, sy / 2], [0.0, sz], indexing="ij")
        return np.stack([v.ravel() for v in g], axis=1)
    r, h = size
    a = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
    rr = r / math.cos(math.pi / 24)
    ring = np.stack([rr * np.cos(a), rr * np.sin(a)], axis=1)
    return np.concatenate([np.c_[ring, np.zeros(24)], np.c_[ring, np.full(24, h)]])


@dataclass
class _Buffers:
    depth: np.ndarray  # float32 (H, W)
    labels: np.ndarray  # int16 (H, W)
    albedo: np.ndarray  # float32 (H, W, 3)
    shade: np.ndarray  # float32 (H, W)
    up: np.ndarray  # bool (H, W): the visible surface faces up (normal z in W > _UP_COS)


_UP_COS = 0.95


def _shade(n_dot_l: np.ndarray | float, light: Lighting) -> np.ndarray | float:
    return light.ambient + light.diffuse * np.maximum(n_dot_l, 0.0)


def _draw_primitive(buf: _Buffers, silhouette: np.ndarray, label: int, shape: str, size: tuple[float, ...],
                    X_CP: np.ndarray, X_WP: np.ndarray, color: tuple[float, float, float], texture: str,
                    light: Lighting, K: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> None:
    H, W = buf.depth.shape
    corners = _primitive_corners(shape, size)
    pc = corners @ X_CP[:3, :3].T + X_CP[:3, 3]
    if np.any(pc[:, 2] <= 1e-3):
        u0, v0, u1, v1 = 0, 0, W, H
    else:
        u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
        v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
        u0 = max(0, int(math.floor(u.min())) - 1)
        u1 = min(W, int(math.ceil(u.max())) + 2)
        v0 = max(0, int(math.floor(v.min())) - 1)
        v1 = min(H, int(math.ceil(v.max())) + 2)
    if u0 >= u1 or v0 >= v1:
        return
    R_CP = X_CP[:3, :3]
    o = tuple(float(v) for v in (-R_CP.T @ X_CP[:3, 3]))  # camera centre in P
    d = _rays_in(R_CP, xs[u0:u1], ys[v0:v1])
    l_P = X_WP[:3, :3].T @ light.l_W
    tint = (0.4 + 0.6 * np.asarray(color, dtype=np.float32)).astype(np.float32)

    with np.errstate(invalid="ignore", over="ignore"):  # inf * 0 on rays that miss: masked out below
        if shape == "box":
            hit, t, face, q = _cast_box(size, o, d)
        else:
            hit, t, face, q = _cast_cylinder(size, o, d)
        q = [np.where(hit, c, np.float32(0.0)) for c in q]
    silhouette[v0:v1, u0:u1] |= hit
    zroi = buf.depth[v0:v1, u0:u1]
    win = hit & (t < zroi)
    if not win.any():
        return
    zroi[win] = t[win]
    buf.labels[v0:v1, u0:u1][win] = label

    if shape == "box":
        sx, sy, sz = size
        top = face == 5
        th, tw = _tex_px(sy), _tex_px(sx)
        top_tex = _float_tex(texture, th, tw, False)
        s_col = (q[0] / sx + 0.5) * (tw - 1)
        s_row = (0.5 - q[1] / sy) * (th - 1)
        rgb = _remap(top_tex, s_col, s_row)
        side_tex = _float_tex(texture, 128, 128, True)
        # side faces: horizontal along the face, vertical along z; bottom like the top
        along = np.where(face < 2, q[1] / sy, q[0] / sx) + 0.5
        vert = np.where(face < 4, 1.0 - q[2] / sz, 0.5 - q[1] / sy)
        rgb_side = _remap(side_tex, along * 127.0, vert * 127.0)
        rgb = np.where(top[..., None], rgb, rgb_side)
        normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], np.float64)
        face_shade = np.asarray(_shade(normals @ l_P, light), dtype=np.float32)
        shade = face_shade[face]
        up = ((normals @ X_WP[2, :3]) > _UP_COS)[face]
    else:
        r, h = size
        cap = face > 0
        top_tex = _float_tex(texture, _tex_px(2 * r), _tex_px(2 * r), False)
        n = top_tex.shape[0] - 1
        rgb_cap = _remap(top_tex, (q[0] / (2 * r) + 0.5) * n, (0.5 - q[1] / (2 * r)) * n)
        ws = _tex_px(2 * math.pi * r)
        hs = _tex_px(h)
        side_tex = _float_tex(texture, hs, ws, True)
        phi = np.arctan2(q[1], q[0])
        rgb_side = _remap(side_tex, (phi / (2 * math.pi) + 0.5) * ws, (1.0 - q[2] / h) * (hs - 1), wrap=True)
        rgb = np.where(cap[..., None], rgb_cap, rgb_side)
        n_dot_l = np.where(face == 0, (q[0] * l_P[0] + q[1] * l_P[1]) / r,
                           np.where(face == 2, l_P[2], -l_P[2]).astype(np.float32))
        shade = np.asarray(_shade(n_dot_l, light), dtype=np.float32)
        Rz = X_WP[2, :3]
        n_z = np.where(face == 0, (q[0] * Rz[0] + q[1] * Rz[1]) / r, np.where(face == 2, Rz[2], -Rz[2]))
        up = n_z > _UP_COS
    buf.up[v0:v1, u0:u1][win] = up[win]
    buf.albedo[v0:v1, u0:u1][win] = rgb[win] * tint
    buf.shade[v0:v1, u0:u1][win] = shade[win]


# ---------------------------------------------------------------------------------------------------------
# table and floor (cached per camera and table)
# ---------------------------------------------------------------------------------------------------------


_BG_CACHE: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_BG_CACHE_SIZE = 8


def _background(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Albedo (H, W, 3), depth (H, W) and table mask (H, W) of the table top and floor, cached."""
    key = repr((scene.camera.to_dict(), scene.table.to_dict(), scene.X_WB.tolist()))
    hit = _BG_CACHE.get(key)
    if hit is None:
        hit = _background_uncached(scene)
        if len(_BG_CACHE) >= _BG_CACHE_SIZE:
            _BG_CACHE.pop(next(iter(_BG_CACHE)))
        _BG_CACHE[key] = hit
    return hit


def _background_uncached(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = scene.camera
    table = scene.table
    xs, ys = _rays(cam.width_px, cam.height_px, cam.fx, cam.fy, cam.cx, cam.cy)
    X_WC = scene.X_WC
    R, p = X_WC[:3, :3], X_WC[:3, 3]
    X = xs[None, :].astype(np.float64)
    Y = ys[:, None].astype(np.float64)
    dW = [R[i, 0] * X + R[i, 1] * Y + R[i, 2] for i in range(3)]  # d_W = R_WC d_C, z-component of d_C = 1
    H, W = cam.height_px, cam.width_px
    with np.errstate(divide="ignore", invalid="ignore"):
        t_tab = (0.0 - p[2]) / dW[2]
        t_flo = (-table.height_below - p[2]) / dW[2]
    t_tab = np.where(t_tab > 0, t_tab, np.inf)
    t_flo = np.where(t_flo > 0, t_flo, np.inf)
    xt, yt = p[0] + t_tab * dW[0], p[1] + t_tab * dW[1]
    x0, x1, y0, y1 = table.bounds_xy
    on_table = np.isfinite(t_tab) & (xt >= x0) & (xt <= x1) & (yt >= y0) & (yt <= y1)
    lx, wy = table.size
    tex = _float_tex(table.texture, _TABLE_TEX, _TABLE_TEX, False)
    # wood grain (texture columns) runs along x of W
    col = np.clip((xt - x0) / lx, 0, 1) * (_TABLE_TEX - 1)
    row = np.clip((yt - y0) / wy, 0, 1) * (_TABLE_TEX - 1)
    col = np.where(on_table, col, 0.0)
    row = np.where(on_table, row, 0.0)
    alb_t = _remap(tex, col, row) * np.asarray(table.color, np.float32)
    ftex = _float_tex(table.floor_texture, 512, 512, False)
    tile = 0.8  # m per floor texture tile
    xf, yf = p[0] + t_flo * dW[0], p[1] + t_flo * dW[1]
    fin = np.isfinite(t_flo)
    colf = np.where(fin, np.mod(xf / tile, 1.0) * 511, 0.0)
    rowf = np.where(fin, np.mod(yf / tile, 1.0) * 511, 0.0)
    alb_f = _remap(ftex, colf, rowf, wrap=True)
    albedo = np.where(on_table[..., None], alb_t, alb_f).astype(np.float32)
    albedo[~(on_table | fin)] = 0.5
    depth = np.where(on_table, t_tab, np.where(fin, t_flo, np.inf)).astype(np.float32)
    for a in (albedo, depth, on_table):
        a.setflags(write=False)
    logger.debug("background rendered for %dx%d camera", W, H)
    return albedo, depth, on_table


def _shadow_map(scene: Scene, light: Lighting) -> np.ndarray:
    """Soft contact shadows on the table plane, 0..1, float32 (H, W)."""
    import cv2

    cam = scene.camera
    H, W = cam.height_px, cam.width_px
    img = np.zeros((H, W), np.float32)
    l_W = light.l_W
    for obj in scene.objects:
        X_WO = obj.X_WO
        for shape, size, X_OP, _, _ in obj.spec.primitives():
            X_WP = X_WO @ X_OP
            pts = _primitive_corners(shape, size) @ X_WP[:3, :3].T + X_WP[:3, 3]
            # slide each point along the light direction down to z = 0
            flat = pts - (pts[:, 2:3] / l_W[2]) * l_W[None, :]
            uv = scene.project(flat)
            if not np.all(np.isfinite(uv)):
                continue
            hull = cv2.convexHull(np.round(uv * 4).astype(np.int32))
            cv2.fillConvexPoly(img, hull, 1.0, lineType=cv2.LINE_AA, shift=2)
    if img.any():
        img = cv2.GaussianBlur(img, (0, 0), 3.0)
    return img


# ---------------------------------------------------------------------------------------------------------
# public entry point
# ---------------------------------------------------------------------------------------------------------


def render(
    scene: Scene,
    *,
    rng: np.random.Generator | None = None,
    lighting: Lighting | None = None,
    noise_std: float = 2.0,
    blur_sigma: float = 0.6,
    shadows: bool = True,
    with_depth: bool = True,
) -> RenderResult:
    """Render ``scene`` as its camera sees it.

    Args:
        scene: table, objects and camera.
        rng: source of the lighting jitter and sensor noise. None renders the nominal image: the given (or
            default) lighting and no noise — the same scene always gives the same pixels. With an rng, the
            same generator state gives the same pixels.
        lighting: the light; None uses :class:`Lighting` jittered by ``rng`` (nominal without rng). A given
            lighting is used as is.
        noise_std: standard deviation of the additive Gaussian sensor noise, in 0..255 intensity units
            (applied only with an rng).
        blur_sigma: optical blur, px (0 disables).
        shadows: draw soft contact shadows on the table.
        with_depth: return the depth image.

    Returns:
        :class:`RenderResult`.
    """
    import cv2

    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        raise ValidationError(f"scene is {type(scene).__name__}", field="scene", expected="a tbbf_planner Scene")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValidationError(f"noise_std is {noise_std!r}", field="noise_std", expected=">= 0 (0..255 units)")
    if not (math.isfinite(blur_sigma) and blur_sigma >= 0):
        raise ValidationError(f"blur_sigma is {blur_sigma!r}", field="blur_sigma", expected=">= 0 px")
    if lighting is None:
        lighting = Lighting.random(rng) if rng is not None else Lighting()
    elif not isinstance(lighting, Lighting):
        raise ValidationError(f"lighting is {type(lighting).__name__}", field="lighting", expected="a Lighting")

    cam = scene.camera
    H, W = cam.height_px, cam.width_px
    K = cam.K
    xs, ys = _rays(W, H, cam.fx, cam.fy, cam.cx, cam.cy)
    bg_albedo, bg_depth, on_table = _background(scene)

    buf = _Buffers(depth=bg_depth.copy(), labels=np.zeros((H, W), np.int16), albedo=bg_albedo.copy(),
                   shade=np.full((H, W), float(_shade(lighting.l_W[2], lighting)), np.float32),
                   up=np.ones((H, W), bool))
    X_CW = np.linalg.inv(scene.X_WC)
    silhouettes: list[np.ndarray] = []
    for k, obj in enumerate(scene.objects, start=1):
        sil = np.zeros((H, W), bool)
        X_WO = obj.X_WO
        for shape, size, X_OP, color, texture in obj.spec.primitives():
            X_WP = X_WO @ X_OP
            _draw_primitive(buf, sil, k, shape, size, X_CW @ X_WP, X_WP, color, texture, lighting, K, xs, ys)
        silhouettes.append(sil)

    if shadows and lighting.shadow_strength > 0 and scene.objects:
        sh = _shadow_map(scene, lighting)
        bg = (buf.labels == 0) & on_table
        buf.shade[bg] *= 1.0 - lighting.shadow_strength * sh[bg]

    gain = np.asarray(lighting.color, np.float32) * np.float32(lighting.brightness * 255.0)
    img = buf.albedo * buf.shade[..., None] * gain
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if rng is not None and noise_std > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_std)
    rgb = np.clip(img + 0.5, 0, 255).astype(np.uint8)

    masks: dict[str, np.ndarray] = {}
    top_masks: dict[str, np.ndarray] = {}
    boxes: dict[str, tuple[int, int, int, int]] = {}
    visible: dict[str, float] = {}
    for k, (obj, sil) in enumerate(zip(scene.objects, silhouettes), start=1):
        m = buf.labels == k
        masks[obj.name] = m
        top_masks[obj.name] = m & buf.up
        n_sil = int(sil.sum())
        n_vis = int(m.sum())
        visible[obj.name] = n_vis / n_sil if n_sil else 0.0
        if n_vis:
            cols = np.flatnonzero(m.any(axis=0))
            rows = np.flatnonzero(m.any(axis=1))
            boxes[obj.name] = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
    depth = buf.depth if with_depth else None
    dt = time.perf_counter() - t0
    logger.debug("rendered %d objects at %dx%d in %.1f ms", len(scene.objects), W, H, dt * 1e3)
    return RenderResult(rgb=rgb, masks=masks, top_masks=top_masks, boxes_px=boxes, visible_fraction=visible,
                        labels=buf.labels,
                        depth=depth, lighting=lighting, seconds=dt)
