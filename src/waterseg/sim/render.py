"""Camera rendering: ray cast, shading (Lambert objects, Fresnel water with reflections and sun
glitter, sky with clouds), fog and rain, and camera effects (exposure, vignetting, noise, JPEG).

Water reflections are ray traced for the mean water plane: a mirrored camera renders what the flat
water reflects, and each water pixel looks that image up along its exact reflected ray for the
wave-perturbed normal (the parallax of the perturbed ray's start point is neglected).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from waterseg.sim._linalg import dot3, rotate
from waterseg.sim.config import ConditionConfig
from waterseg.sim.noise import Texture, remap_points
from waterseg.sim.raycast import HILLS_ID, WATER_ID, Hits, cast_grid
from waterseg.sim.scene import MATERIAL_NAMES, MATERIALS, Primitives, Scene

__all__ = ["CameraView", "RenderContext", "Textures", "apply_camera_effects", "render_view"]

MIRROR = np.diag([1.0, 1.0, -1.0])
_MAT_COLOR = np.array([MATERIALS[n].color for n in MATERIAL_NAMES])
_MAT_EMISSIVE = np.array([MATERIALS[n].emissive for n in MATERIAL_NAMES])
_MAT_TEXSCALE = np.array([MATERIALS[n].texture_scale for n in MATERIAL_NAMES])
_MAT_TEXSTRENGTH = np.array([MATERIALS[n].texture_strength for n in MATERIAL_NAMES])
_MAT_WINDOWS = np.array([MATERIALS[n].texture == "windows" for n in MATERIAL_NAMES])
_MAT_HULL = np.array([MATERIALS[n].texture == "hull" for n in MATERIAL_NAMES])
_HILLS_MAT = MATERIAL_NAMES.index("hills")


@dataclass
class Textures:
    detail: Texture  # object surfaces
    waves_large: Texture
    waves_small: Texture
    water_body: Texture
    clouds: Texture


@dataclass
class CameraView:
    """A pinhole camera: R_wc (3, 3) camera-to-world rotation, C (3,) centre, K (3, 3), size (W, H)."""

    R_wc: np.ndarray
    C: np.ndarray
    K: np.ndarray
    size: tuple[int, int]

    def rays(self) -> np.ndarray:
        """(H, W, 3) world ray directions with unit camera-z (so the ray parameter is the depth)."""
        w, h = self.size
        Kinv = np.linalg.inv(self.K)
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        cam = rotate(np.stack([u, v, np.ones_like(u)], axis=-1), Kinv)
        return rotate(cam, self.R_wc)

    def blocks(self, mirrored: bool = False) -> Callable[[np.ndarray], list[tuple[slice, slice]]]:
        """The culling function for :func:`cast_grid`: pixel rectangle a box's corners project into."""
        w, h = self.size
        R_cw = self.R_wc.T
        C = self.C
        K = self.K

        def blocks(corners: np.ndarray) -> list[tuple[slice, slice]]:
            pts = corners @ MIRROR if mirrored else corners
            cam = (pts - C) @ R_cw.T
            cam = _clip_to_near(cam, 0.05)
            if cam.shape[0] == 0:
                return []
            z = cam[:, 2]
            uv = cam[:, :2] / z[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            lo = np.clip(np.floor(uv.min(axis=0)) - 1, -1, 1e6).astype(int)
            hi = np.clip(np.ceil(uv.max(axis=0)) + 2, -1, 1e6).astype(int)
            u0, u1, v0, v1 = max(lo[0], 0), min(hi[0], w), max(lo[1], 0), min(hi[1], h)
            if u0 >= u1 or v0 >= v1:
                return []
            return [(slice(v0, v1), slice(u0, u1))]

        return blocks


_EDGES = [(i, i ^ b) for i in range(8) for b in (1, 2, 4) if not i & b]


def _clip_to_near(cam: np.ndarray, near: float) -> np.ndarray:
    """The box corners (8, 3) in front of the plane z = near, plus where the box edges cross it."""
    z = cam[:, 2]
    front = z > near
    if front.all() or not front.any():
        return cam[front]
    extra = []
    for a, b in _EDGES:
        if front[a] != front[b]:
            s = (near - z[a]) / (z[b] - z[a])
            extra.append(cam[a] + s * (cam[b] - cam[a]))
    return np.vstack([cam[front], np.array(extra)])


@dataclass
class RenderContext:
    scene: Scene
    prims: Primitives
    cond: ConditionConfig
    tex: Textures
    t: float  # seconds
    sun: np.ndarray  # (3,) unit, world
    wave_gain: float  # 0 in calm spans
    heading0: float = 0.0


def sun_direction(cond: ConditionConfig) -> np.ndarray:
    el, az = math.radians(cond.sun_elevation_deg), math.radians(cond.sun_azimuth_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def sky_color(ctx: RenderContext, d: np.ndarray) -> np.ndarray:
    """Radiance (N, 3) of the sky in world directions d (N, 3) (any length)."""
    cond = ctx.cond
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    dz = np.clip(dn[:, 2], 0.0, 1.0)
    g = np.sqrt(dz)[:, None]
    col = np.asarray(cond.sky_horizon) * (1 - g) + np.asarray(cond.sky_zenith) * g
    if cond.sun_intensity > 0 and ctx.sun[2] > -0.1:
        cs = np.clip(dot3(dn, ctx.sun), 0.0, 1.0)
        glow = 0.35 * cs**16 + 0.5 * cs**256 + 4.0 * (cs > 0.99996)
        col = col + glow[:, None] * np.asarray(cond.sun_color) * cond.sun_intensity
    if cond.cloud_cover > 0:
        up = dn[:, 2] > 0.004
        if up.any():
            du = dn[up]
            px = du[:, 0] / du[:, 2] * 1000.0
            py = du[:, 1] / du[:, 2] * 1000.0
            n = 0.8 * ctx.tex.clouds.sample(px + 3.0 * ctx.t, py) + 0.45 * ctx.tex.clouds.sample(
                0.37 * py - 0.29 * px + 1234.0, 0.37 * px + 0.29 * py - 77.0
            )
            thr = 1.2 - 2.4 * cond.cloud_cover
            a = np.clip((n - thr) / 1.0, 0.0, 1.0) * np.clip(du[:, 2] / 0.03, 0.0, 1.0)
            shade = 0.85 + 0.15 * np.clip(n - thr, 0, 1)
            cc = (
                np.asarray(cond.cloud_color)
                * shade[:, None]
                * max(0.3, min(1.0, cond.sun_intensity + cond.ambient))
            )
            col[up] = col[up] * (1 - a[:, None]) + cc * a[:, None]
    return col


def _object_albedo(
    ctx: RenderContext, hits_prim: np.ndarray, X: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N, 3) and night emission (N, 3) at object hit points X (N, 3) with world normals n."""
    prims = ctx.prims
    is_hill = hits_prim == HILLS_ID
    pi = np.where(is_hill, 0, hits_prim)
    mat = np.where(is_hill, _HILLS_MAT, prims.material[pi] if len(prims) else _HILLS_MAT)
    albedo = _MAT_COLOR[mat].copy()
    emissive = np.zeros_like(albedo)
    if len(prims):
        oc = np.where(is_hill[:, None], 0.0, prims.object_center[pi])
        yaw = np.where(is_hill, 0.0, prims.yaw[pi])
    else:
        oc, yaw = np.zeros_like(X), np.zeros(len(X))
    c, s = np.cos(yaw), np.sin(yaw)
    rel = X - oc
    lx = c * rel[:, 0] + s * rel[:, 1]
    ly = -s * rel[:, 0] + c * rel[:, 1]
    lz = rel[:, 2]
    vertical = np.abs(n[:, 2]) < 0.7
    u = np.where(vertical, lx + ly, lx)
    v = np.where(vertical, lz, ly)
    scale = _MAT_TEXSCALE[mat]
    tex = ctx.tex.detail.sample(u / scale, v / scale)
    albedo *= np.clip(1.0 + _MAT_TEXSTRENGTH[mat] * tex, 0.2, 2.0)[:, None]
    windows = _MAT_WINDOWS[mat] & vertical
    if windows.any():
        fu = np.mod(u / 3.0, 1.0)
        fv = np.mod(v / 3.2, 1.0)
        win = windows & (fu > 0.2) & (fu < 0.7) & (fv > 0.35) & (fv < 0.8) & (v > 2.0)
        albedo[win] = (0.1, 0.12, 0.16)
        if ctx.cond.night:
            cell = (np.floor(u / 3.0) * 7919 + np.floor(v / 3.2) * 104729 + pi * 31) % 97
            lit = win & (cell < 40)
            emissive[lit] = _MAT_EMISSIVE[mat[lit]]
    hull = _MAT_HULL[mat] & (lz < 0.12)
    albedo[hull] *= 0.35
    if ctx.cond.night:
        glow = ~_MAT_WINDOWS[mat]
        emissive[glow] += 0.5 * _MAT_EMISSIVE[mat[glow]]
    return albedo, emissive


def shade_objects(ctx: RenderContext, prim: np.ndarray, X: np.ndarray, n: np.ndarray) -> np.ndarray:
    cond = ctx.cond
    albedo, emissive = _object_albedo(ctx, prim, X, n)
    ambient_col = cond.ambient * (np.asarray(cond.sky_horizon) + np.asarray(cond.sky_zenith)) / 2
    light = ambient_col[None, :] * (0.75 + 0.25 * np.clip(n[:, 2:3], -1, 1))
    if cond.sun_intensity > 0:
        lam = np.clip(dot3(n, ctx.sun), 0.0, 1.0)
        light = light + lam[:, None] * np.asarray(cond.sun_color) * cond.sun_intensity
    return albedo * light + emissive


def water_normals(ctx: RenderContext, X: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Wave-perturbed unit normals (N, 3) at water points X (N, 3); ``footprint`` metres per pixel."""
    cond = ctx.cond
    slope = cond.wave_slope * ctx.wave_gain
    if slope <= 0:
        return np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(X), 1))
    x, y, t = X[:, 0], X[:, 1], ctx.t
    sx = np.zeros(len(X), np.float32)
    sy = np.zeros(len(X), np.float32)
    for tex, speed, weight in (
        (ctx.tex.waves_large, (0.9, 0.3), 0.75),
        (ctx.tex.waves_small, (-0.4, 0.7), 0.55),
    ):
        gx, gy = tex.gradient((x + speed[0] * t) / cond.wave_scale, (y + speed[1] * t) / cond.wave_scale)
        wl = tex.period * cond.wave_scale / 24.0  # dominant slope wavelength
        atten = np.float32(weight) / (1.0 + (footprint * np.float32(1.0 / wl)) ** 2)
        sx += gx * atten
        sy += gy * atten
    sx *= np.float32(-slope)
    sy *= np.float32(-slope)
    inv = 1.0 / np.sqrt(sx * sx + sy * sy + 1.0)
    return np.column_stack([sx * inv, sy * inv, inv])


def shade_water(
    ctx: RenderContext,
    view: CameraView,
    d: np.ndarray,
    X: np.ndarray,
    dist: np.ndarray,
    dnorm: np.ndarray,
    reflection: tuple[np.ndarray, float],
) -> np.ndarray:
    """Radiance of water pixels: Fresnel mix of body colour and reflection, plus sun glitter."""
    cond = ctx.cond
    footprint = dist / view.K[0, 0]
    n = water_normals(ctx, X, footprint)
    dn = d / dnorm[:, None]
    v = -dn
    cos_t = np.clip(np.einsum("ij,ij->i", n, v), 0.02, 1.0)
    F = 0.02 + 0.98 * (1 - cos_t) ** 5
    # exact reflected ray, looked up in the mirrored-camera image
    r = dn - 2 * np.einsum("ij,ij->i", dn, n)[:, None] * n
    r[:, 2] = np.maximum(r[:, 2], 1e-4)
    q_world = r.copy()
    q_world[:, 2] = -q_world[:, 2]  # mirrored back: the real camera ray that sees the same mirrored scene
    q_cam = rotate(q_world, view.R_wc.T)
    qz = np.maximum(q_cam[:, 2], 1e-6)
    fx, fy, cx, cy = (float(view.K[i, j]) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
    qu = fx * q_cam[:, 0] / qz + cx
    qv = fy * q_cam[:, 1] / qz + cy
    refl_img, rs = reflection
    refl = _lookup(refl_img, (qu + 0.5) * rs - 0.5, (qv + 0.5) * rs - 0.5)
    # body colour with turbidity / foam texture
    tex_gain = cond.water_texture * ctx.wave_gain
    body = np.asarray(cond.water_color, np.float32) * np.float32(
        cond.ambient + 0.35 * max(0.0, float(ctx.sun[2])) * cond.sun_intensity + 0.2
    )
    body = np.tile(body, (len(X), 1))
    if tex_gain > 0:
        tb = ctx.tex.water_body.sample(X[:, 0] / 6.0, X[:, 1] / 6.0)
        atten = np.float32(tex_gain) / (1.0 + (footprint * np.float32(1 / 0.08)) ** 2)
        body *= np.clip(1.0 + tb * atten, 0.3, 2.0)[:, None]
    col = (1 - F)[:, None] * body + F[:, None] * refl
    if cond.glitter > 0 and cond.sun_intensity > 0 and ctx.sun[2] > 0:
        sun = ctx.sun.astype(np.float32)
        h = sun + v
        h /= np.sqrt(np.einsum("ij,ij->i", h, h))[:, None]
        facing = dot3(n, sun) > 0
        nh = np.einsum("ij,ij->i", n, h)
        # x ** shininess is below 1e-4 of the peak unless x > 1 - 9.2 / shininess: evaluate only there
        hot = facing & (nh > 1.0 - 9.2 / cond.shininess)
        spec = np.zeros(len(X), np.float32)
        spec[hot] = np.clip(nh[hot], 0.0, 1.0) ** np.float32(cond.shininess)
        col = col + (np.float32(cond.glitter * cond.sun_intensity * 2.0) * spec)[:, None] * np.asarray(
            cond.sun_color, np.float32
        )
    return col


def _lookup(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return remap_points(img, u, v, cv2.BORDER_REPLICATE)


def _fog(ctx: RenderContext, col: np.ndarray, dist: np.ndarray) -> np.ndarray:
    vis = ctx.cond.fog_visibility
    if vis <= 0:
        return col
    T = np.exp(np.minimum(dist, 1e6) * np.float32(-3.0 / vis))[:, None]
    fog = np.asarray(ctx.cond.fog_color, np.float32) * np.float32(
        min(1.0, ctx.cond.ambient + 0.5 * ctx.cond.sun_intensity)
    )
    return col * T + fog * (1 - T)


def _sky_image(
    ctx: RenderContext, view: CameraView, rows: slice, mirrored: bool, step: int = 4
) -> np.ndarray:
    """Sky radiance for the pixel rows ``rows`` of ``view``, computed on a coarse grid and upsampled.

    The sky is smooth in the direction of view, so a 1/step grid loses nothing visible but the sharpness
    of the sun's disk. ``mirrored``: for the rays mirrored in the water plane.
    """
    w = view.size[0]
    r0, r1 = rows.start, rows.stop
    hc, wc = max(2, -(-(r1 - r0) // step)), max(2, -(-w // step))
    u = (np.arange(wc) + 0.5) * (w / wc) - 0.5
    v = r0 + (np.arange(hc) + 0.5) * ((r1 - r0) / hc) - 0.5
    uu, vv = np.meshgrid(u, v)
    cam = rotate(np.stack([uu, vv, np.ones_like(uu)], axis=-1), np.linalg.inv(view.K))
    d = rotate(cam, view.R_wc).reshape(-1, 3)
    if mirrored:
        d[:, 2] = -d[:, 2]
    coarse = sky_color(ctx, d).reshape(hc, wc, 3).astype(np.float32)
    return cv2.resize(coarse, (w, r1 - r0), interpolation=cv2.INTER_LINEAR).astype(np.float64)


def _shade_hits(
    ctx: RenderContext,
    view: CameraView,
    origin: np.ndarray,
    dirs: np.ndarray,
    hits: Hits,
    reflection: tuple[np.ndarray, float] | None,
    sky_img: np.ndarray,
    norms: np.ndarray,
) -> np.ndarray:
    """Radiance (H, W, 3) of a grid of rays given their hits (water needs the reflection image).

    norms: (H, W) lengths of the ray directions."""
    H, W = dirs.shape[:2]
    d = dirs.reshape(-1, 3)
    prim = hits.prim.ravel()
    t = hits.t.ravel()
    norms = norms.ravel()
    sky = prim == -1
    out = sky_img.reshape(-1, 3).astype(np.float32, copy=True)
    origin = np.asarray(origin, dtype=np.float32)
    obj = (prim >= 0) | (prim == HILLS_ID)
    if obj.any():
        X = origin + t[obj, None] * d[obj]
        out[obj] = shade_objects(ctx, prim[obj], X, hits.normal.reshape(-1, 3)[obj])
    water = prim == WATER_ID
    if water.any():
        assert reflection is not None
        X = origin + t[water, None] * d[water]
        out[water] = shade_water(ctx, view, d[water], X, t[water] * norms[water], norms[water], reflection)
    dist = np.where(sky, np.inf, t * norms)
    out = _fog(ctx, out, dist)
    return out.reshape(H, W, 3)


def render_view(
    ctx: RenderContext, view: CameraView, dirs: np.ndarray | None = None, norms: np.ndarray | None = None
) -> tuple[np.ndarray, Hits]:
    """Linear radiance (H, W, 3) and the primary hits (t = depth along the optical axis) of one camera.

    dirs (H, W, 3): the view's world ray directions (default: computed); norms (H, W): their lengths."""
    dirs = view.rays() if dirs is None else dirs
    norms = np.sqrt(np.einsum("...i,...i->...", dirs, dirs)) if norms is None else norms
    origin = view.C
    hits = cast_grid(ctx.prims, ctx.scene, origin, dirs, view.blocks())
    reflection = None
    if np.any(hits.prim == WATER_ID):
        reflection = _reflection_image(ctx, view)
    sky_img = _sky_image(ctx, view, slice(0, dirs.shape[0]), mirrored=False)
    return _shade_hits(ctx, view, origin, dirs, hits, reflection, sky_img, norms), hits


def _reflection_image(ctx: RenderContext, view: CameraView, scale: float = 0.5) -> tuple[np.ndarray, float]:
    """What the flat water reflects: the scene seen by the camera mirrored in z = 0, rendered at
    ``scale`` times the resolution (waves blur reflections anyway). Returns the image and its scale."""
    W, H = view.size
    w, h = max(2, round(W * scale)), max(2, round(H * scale))
    sx, sy = w / W, h / H
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    small = CameraView(view.R_wc, view.C, S @ view.K, (w, h))
    dirs = small.rays().astype(np.float32)
    norms = np.sqrt(np.einsum("...i,...i->...", dirs, dirs))
    out = np.empty((h, w, 3), np.float32)
    rows = np.flatnonzero((dirs[..., 2] < 0.03 * norms).any(axis=1))
    r0 = int(rows.min()) if rows.size else h
    if r0 > 0:  # rows above the horizon reflect nothing; lookups rarely land there
        out[:r0] = np.asarray(ctx.cond.sky_horizon)
    if r0 < h:
        d = dirs[r0:].copy()
        d[..., 2] = -d[..., 2]  # mirrored rays
        origin = view.C @ MIRROR
        with np.errstate(divide="ignore"):
            t_lo = np.where(d[..., 2] > 0, -float(origin[2]) / d[..., 2], np.inf).astype(d.dtype)
        full_blocks = small.blocks(mirrored=True)

        def blocks(corners: np.ndarray) -> list[tuple[slice, slice]]:
            out_blocks = []
            for rs, cs in full_blocks(corners):
                a, b = max(rs.start - r0, 0), rs.stop - r0
                if b > a:
                    out_blocks.append((slice(a, b), cs))
            return out_blocks

        hits = cast_grid(ctx.prims, ctx.scene, origin, d, blocks, t_lo=t_lo, water=False)
        miss = ~np.isfinite(t_lo)
        sky_img = _sky_image(ctx, small, slice(r0, h), mirrored=True, step=2)
        out[r0:] = _shade_hits(ctx, small, origin, d, hits, None, sky_img, norms[r0:])
        # reflected rays that never leave the water (pointing down) see the horizon colour
        out[r0:][miss] = np.asarray(ctx.cond.sky_horizon)
    return out, sx


_NOISE_BANK: dict[int, np.ndarray] = {}


def _noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """n standard normal float32 values: a random window of a fixed bank with a random sign.

    Drawing 10^6 normals per image costs ~10 ms; a window of a 2^22-value bank (fixed seed) costs
    next to nothing and is independent between images and frames for any practical purpose.
    """
    bank_size = 1 << 22
    if n > bank_size // 2:
        return rng.standard_normal(n, dtype=np.float32)
    bank = _NOISE_BANK.get(bank_size)
    if bank is None:
        bank = np.random.default_rng(0x5EED).standard_normal(bank_size, dtype=np.float32)
        _NOISE_BANK[bank_size] = bank
    start = int(rng.integers(0, bank_size - n))
    sign = np.float32(1.0 if rng.random() < 0.5 else -1.0)
    return bank[start : start + n] * sign


def apply_camera_effects(radiance: np.ndarray, cond: ConditionConfig, rng: np.random.Generator) -> np.ndarray:
    """Exposure, rain streaks, vignetting, tone curve, sensor noise and 8-bit quantisation (and JPEG)."""
    H, W = radiance.shape[:2]
    img = radiance.astype(np.float32) * np.float32(cond.exposure)
    if cond.rain > 0:
        layer = np.zeros((H, W), np.float32)
        n = int(cond.rain * 0.004 * H * W)
        xs = rng.uniform(0, W, n)
        ys = rng.uniform(0, H, n)
        ln = rng.uniform(0.02, 0.08, n) * H
        ang = rng.normal(0.15, 0.05, n)
        br = rng.uniform(0.05, 0.2, n)
        for x, y, length, a, b in zip(xs, ys, ln, ang, br, strict=True):
            x2, y2 = x + length * math.sin(a), y + length * math.cos(a)
            cv2.line(layer, (int(x), int(y)), (int(x2), int(y2)), float(b), 1, cv2.LINE_AA)
        layer = np.asarray(cv2.GaussianBlur(layer, (3, 3), 0), np.float32)
        img = img * np.float32(1 - 0.25 * cond.rain) + layer[..., None] + np.float32(0.1 * cond.rain)
    if cond.vignetting > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
        img *= (1.0 - np.float32(cond.vignetting) * r2 / 2.0)[..., None]
    out = np.clip(img, 0.0, 1.0) ** np.float32(1 / 2.2) * np.float32(255.0)
    if cond.noise_sigma > 0:
        sigma = np.float32(cond.noise_sigma) * (0.5 + np.sqrt(out / np.float32(255.0)))
        out = out + _noise(rng, out.size).reshape(out.shape) * sigma
    img8 = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    if cond.jpeg_quality > 0:
        ok, enc = cv2.imencode(".jpg", img8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(cond.jpeg_quality)])
        if ok:
            dec = cv2.imdecode(enc, cv2.IMREAD_COLOR)
            if dec is not None:
                img8 = np.ascontiguousarray(dec[..., ::-1])
    return img8
