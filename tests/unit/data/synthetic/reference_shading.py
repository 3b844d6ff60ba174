"""Frozen reference: the synthetic world's camera rendering as it was before the faster render path (#21).

Plain whole-image numpy on [K, 3] arrays, kept here only so tests can check that the fast path in
``unipad.data.synthetic.sensors`` produces the same images and depth maps. Uses only the public
``MeshScene`` raycasts (``cast_rays``, ``occluded``) and its ``attrs``; do not optimise this file.
"""
from __future__ import annotations

import numpy as np

from unipad.data.synthetic import sensors as S


def pixel_rays(rig: S.CameraRig, cam: int) -> tuple[np.ndarray, np.ndarray]:
    H, W = rig.image_size
    K = rig.intrinsics[cam]
    R = rig.cam2lidar[cam, :3, :3].astype(np.float32)
    u = ((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]).astype(np.float32)
    v = ((np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]).astype(np.float32)
    d = u[None, :, None] * R[:, 0] + v[:, None, None] * R[:, 1] + R[:, 2]
    return rig.cam2lidar[cam, :3, 3], d.reshape(-1, 3)


def texcoords(attrs: S.SurfaceAttributes, prim: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """[K, 3]."""
    tt = np.take(attrs.tri_tex, prim, axis=0)
    w = np.empty((len(prim), 3), dtype=np.float32)
    w[:, 0] = 1.0
    w[:, 1:] = uv
    return np.einsum("kj,kjc->kc", w, tt)


def render_cameras(scene: S.MeshScene, rig: S.CameraRig, sun: np.ndarray, shadows: bool = True,
                   max_rays_per_cast: int = 2_000_000) -> tuple[np.ndarray, np.ndarray]:
    H, W = rig.image_size
    HW = H * W
    n = len(rig.intrinsics)
    images = np.empty((n, 3, H, W), dtype=np.uint8)
    depth = np.empty((n, H, W), dtype=np.float32)
    sun = np.asarray(sun, dtype=np.float32)
    per = max(1, int(max_rays_per_cast) // HW)
    for c0 in range(0, n, per):
        cams = range(c0, min(n, c0 + per))
        k = len(cams)
        rays = np.empty((k * HW, 6), dtype=np.float32)
        for j, cam in enumerate(cams):
            rays[j * HW:(j + 1) * HW, :3], rays[j * HW:(j + 1) * HW, 3:] = pixel_rays(rig, cam)
        hit = scene.cast_rays(rays)
        t = hit["t_hit"]
        ok = np.isfinite(t)
        depth[c0:c0 + k] = np.where(ok, t, np.float32(0.0)).reshape(k, H, W)
        dirs = rays[:, 3:]
        unit = dirs / np.sqrt(np.einsum("ij,ij->i", dirs, dirs))[:, None]
        prim = np.where(ok, hit["prim"], 0)
        points = rays[:, :3] + dirs * np.where(ok, t, np.float32(0.0))[:, None]
        rgb = shade_hits(scene, points, unit, prim, hit["uv"], hit["normal"], sun, shadows)
        miss = np.flatnonzero(~ok)
        rgb[miss] = sky_colour(unit[miss], sun)
        np.clip(rgb, 0.0, 1.0, out=rgb)
        rgb8 = (rgb * 255.0 + 0.5).astype(np.uint8)
        images[c0:c0 + k] = rgb8.reshape(k, H, W, 3).transpose(0, 3, 1, 2)
    return images, depth


def sky_colour(unit_dirs: np.ndarray, sun: np.ndarray) -> np.ndarray:
    a = np.clip(unit_dirs[:, 2] * 2.5, 0.0, 1.0)[:, None] ** 0.7
    glow = np.clip(unit_dirs[:, 0] * sun[0] + unit_dirs[:, 1] * sun[1] + unit_dirs[:, 2] * sun[2], 0.0, 1.0) ** 64
    return S.SKY_HORIZON * (1 - a) + S.SKY_ZENITH * a + 0.35 * glow[:, None]


def shade_hits(scene, points, unit, prim, uv, normal, sun, shadows):
    sign = np.where(np.einsum("ij,ij->i", normal, unit) > 0, np.float32(-1.0), np.float32(1.0))
    normal *= sign[:, None]
    q = texcoords(scene.attrs, prim, uv)
    colour = surface_colour(q, scene.attrs, prim, normal)
    lam = np.maximum(normal[:, 0] * sun[0] + normal[:, 1] * sun[1] + normal[:, 2] * sun[2], np.float32(0.0))
    if shadows:
        lit = np.flatnonzero(lam > 0)
        if len(lit):
            p = points[lit] + np.float32(2e-3) * normal[lit]
            lam[lit[scene.occluded(p, np.broadcast_to(sun, p.shape))]] = 0.0
    shade = np.float32(S.AMBIENT) + np.float32(0.08) * normal[:, 2] + np.float32(S.DIFFUSE) * lam
    colour *= shade[:, None]
    return colour


def hash01(seed: np.ndarray, *coords: np.ndarray) -> np.ndarray:
    h = seed.astype(np.uint32) * np.uint32(0x9E3779B1)
    for k, c in enumerate(coords):
        h ^= c.astype(np.int32).view(np.uint32) * np.uint32((0x85EBCA77, 0xC2B2AE3D, 0x27D4EB2F)[k])
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def value_noise(x: np.ndarray, y: np.ndarray, seed: np.ndarray) -> np.ndarray:
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = hash01(seed, x0, y0), hash01(seed, x0 + 1, y0)
    c, d = hash01(seed, x0, y0 + 1), hash01(seed, x0 + 1, y0 + 1)
    return (a + (b - a) * sx) * (1 - sy) + (c + (d - c) * sx) * sy


def _frac(x):
    return x - np.floor(x)


def surface_colour(q, attrs, prim, normal):
    colour = attrs.albedo[prim].copy()
    tex = attrs.texture[prim]
    seed = attrs.seed[prim]
    q = q.astype(np.float32, copy=False)
    for tid in np.flatnonzero(np.bincount(tex, minlength=10)):
        m = np.flatnonzero(tex == tid)
        x, y, z, sd = q[m, 0], q[m, 1], q[m, 2], seed[m]
        alb = colour[m]
        if tid == S.TEX_PLAIN:
            f = 0.94 + 0.12 * value_noise(x * 2 + z, y * 2 - z, sd)
        elif tid == S.TEX_PAINT:
            f = 0.9 + 0.2 * value_noise((x + z) * 1.5, (y - z) * 1.5, sd)
        elif tid == S.TEX_ASPHALT:
            grain = hash01(sd, np.floor(x * 12), np.floor(y * 12)) - 0.5
            f = 0.78 + 0.3 * value_noise(x * 0.7, y * 0.7, sd) + 0.18 * grain
            white, yellow = S.lane_markings(x, y)
            alb = np.where(white[:, None], np.float32([0.92, 0.92, 0.9]), alb)
            alb = np.where(yellow[:, None], np.float32([0.9, 0.74, 0.18]), alb)
            f = np.where(white | yellow, 0.95 + 0.05 * f, f)
        elif tid == S.TEX_TILES:
            fu, fv = _frac(x * 2), _frac(y * 2)
            joint = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) < 0.05
            f = np.where(joint, 0.62, 0.88 + 0.24 * hash01(sd, np.floor(x * 2), np.floor(y * 2)))
        elif tid == S.TEX_GRASS:
            f = 0.6 + 0.5 * value_noise(x * 0.4, y * 0.4, sd) + 0.3 * (value_noise(x * 3, y * 3, sd + 7) - 0.5)
        elif tid == S.TEX_GRAVEL:
            f = 0.72 + 0.45 * hash01(sd, np.floor(x * 6), np.floor(y * 6))
        elif tid == S.TEX_FACADE:
            along, up = x + y, z
            fa, fu = _frac(along / 2.8), _frac(up / 3.2)
            window = (fa > 0.2) & (fa < 0.8) & (fu > 0.3) & (fu < 0.85) & (up > 1.2)
            row = np.floor(up / 0.3)
            bx = along / 0.6 + 0.5 * np.mod(row, 2)
            mortar = (_frac(up / 0.3) < 0.1) | (_frac(bx) < 0.06)
            f = np.where(mortar, 1.18, 0.82 + 0.3 * hash01(sd, np.floor(bx), row))
            lum = 0.6 + 0.9 * hash01(sd + 1, np.floor(along / 2.8), np.floor(up / 3.2))
            alb = np.where(window[:, None], np.float32([0.12, 0.16, 0.22]) * lum[:, None], alb)
            f = np.where(window, 1.0, f)
            roof = np.abs(normal[m, 2]) > 0.7
            f = np.where(roof, 0.75 + 0.2 * value_noise(x, y, sd), f)
            alb = np.where(roof[:, None], colour[m] * 0.8, alb)
        elif tid == S.TEX_FOLIAGE:
            leaves = hash01(sd, np.floor(x * 9), np.floor(z * 9)) - 0.5
            f = 0.5 + 0.8 * value_noise((x + z) * 2.5, (y - z) * 2.5, sd) + 0.2 * leaves
        elif tid == S.TEX_BARK:
            f = 0.7 + 0.45 * value_noise((x + y) * 12, z * 1.5, sd)
        elif tid == S.TEX_BANDS:
            band = _frac((z + 0.5 * (x + y)) * 2.5) < 0.4
            alb = np.where(band[:, None], np.float32([0.92, 0.92, 0.92]), alb)
            f = np.ones_like(x)
        colour[m] = alb * f[:, None]
    return colour
