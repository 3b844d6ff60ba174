"""Sensors of the synthetic world: a spinning LiDAR and six pinhole cameras, by raycasting.

Frames: everything here is in the LiDAR frame of the current frame (x forward, y left,
z up, metres). Cameras use the OpenCV convention (x right, y down, z forward); pixel
(r, c) is sampled through its centre (c + 0.5, r + 0.5), so ``project_points`` of a hit
point returns exactly that pixel centre.

Camera colour = albedo (per triangle) x procedural texture (hashed value noise, tiles,
bricks and windows, lane markings ...; evaluated on interpolated texture coordinates so
textures stick to moving objects) x (ambient + Lambert(normal, sun) x shadow), and a sky
gradient where the ray hits nothing. LiDAR intensity = 255 x reflectivity x |cos incidence|.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from unipad.data.cameras import CAMERA_NAMES
from unipad.data.classes import SEG_INDEX
from unipad.data.open3d_import import import_open3d
from unipad.data.points import INTENSITY, NUM_POINT_COLUMNS, RING, TIME_LAG
from unipad.geometry import make_lidar2img

# yaw (deg, about +z from +x) and mount offset from the LiDAR (x, y, z metres), nuScenes-like.
CAMERA_YAWS_DEG: tuple[float, ...] = (0.0, -55.0, 55.0, 180.0, 110.0, -110.0)
CAMERA_OFFSETS: tuple[tuple[float, float, float], ...] = (
    (0.76, 0.0, -0.33),
    (0.61, -0.49, -0.34),
    (0.58, 0.49, -0.33),
    (-0.91, 0.0, -0.27),
    (0.10, 0.48, -0.28),
    (0.11, -0.48, -0.28),
)

# texture ids (per triangle)
TEX_PLAIN, TEX_PAINT, TEX_ASPHALT, TEX_TILES, TEX_GRASS, TEX_GRAVEL, TEX_FACADE, TEX_FOLIAGE, TEX_BARK, TEX_BANDS = (
    range(10)
)
LANE_MARKING_REFLECTIVITY = 0.7
AMBIENT = 0.32
DIFFUSE = 0.78
SKY_HORIZON = np.array([0.80, 0.86, 0.93], dtype=np.float32)
SKY_ZENITH = np.array([0.30, 0.50, 0.85], dtype=np.float32)
_DRIVEABLE = SEG_INDEX["driveable_surface"]


# ----------------------------------------------------------------------------- scene


@dataclass
class SurfaceAttributes:
    """Per-triangle attributes of a scene (``triangles`` index the scene's vertex array).

    Attributes:
        triangles: [T, 3] int64.
        tri_tex: [T, 3, 3] float32 texture coordinates of the triangle as (t0, t1 - t0, t2 - t0),
            so a hit with barycentric (u, v) has coordinates t0 + u (t1 - t0) + v (t2 - t0).
        label: [T] int64 lidarseg 1..16; instance: [T] int64 (0 = stuff); albedo: [T, 3] float32;
        texture: [T] int64 ``TEX_*``; reflect: [T] float32 LiDAR reflectivity; seed: [T] int64.
    """

    triangles: np.ndarray
    tri_tex: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    albedo: np.ndarray
    texture: np.ndarray
    reflect: np.ndarray
    seed: np.ndarray

    @classmethod
    def from_mesh(cls, mesh: Any, vertex_offset: int = 0) -> "SurfaceAttributes":
        """From a ``meshes.Mesh`` whose vertices will sit at ``vertex_offset`` in the scene."""
        vt = mesh.vert_tex[mesh.triangles].astype(np.float32).reshape(-1, 3, 3)
        tri_tex = np.stack([vt[:, 0], vt[:, 1] - vt[:, 0], vt[:, 2] - vt[:, 0]], axis=1)
        return cls(mesh.triangles + vertex_offset, tri_tex, mesh.tri_label, mesh.tri_instance, mesh.tri_albedo,
                   mesh.tri_texture, mesh.tri_reflect, mesh.tri_seed)

    @classmethod
    def concatenate(cls, parts: Sequence["SurfaceAttributes"]) -> "SurfaceAttributes":
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("triangles", "tri_tex", "label", "instance", "albedo", "texture", "reflect", "seed")))


class MeshScene:
    """An Open3D ``RaycastingScene`` over one triangle soup plus its surface attributes.

    Args:
        vertices: [V, 3] float64, LiDAR frame.
        attrs: attributes whose ``triangles`` index ``vertices``.
        nthreads: Open3D threads (0 = automatic).
    """

    def __init__(self, vertices: np.ndarray, attrs: SurfaceAttributes, nthreads: int = 1) -> None:
        o3d = import_open3d()
        self.o3d = o3d
        self.attrs = attrs
        self.nthreads = int(nthreads)
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        if len(attrs.triangles):
            self.scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(attrs.triangles, dtype=np.uint32)),
            )

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of rays; ``t_hit`` is in units of the direction's length (inf = miss).

        Args:
            origins: [K, 3] or [3]; directions: [K, 3] (need not be unit length).
        Returns:
            t_hit [K] float32, prim [K] int64 (-1 = miss), uv [K, 2], normal [K, 3] float32 (unit).
        """
        rays = np.empty((len(directions), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        return self.cast_rays(rays)

    def cast_rays(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """``cast`` for a prepared float32 ray array [K, 6] (origin, direction)."""
        out = self.scene.cast_rays(self.o3d.core.Tensor(rays), nthreads=self.nthreads)
        prim = out["primitive_ids"].numpy().astype(np.int64)
        prim[prim == self.o3d.t.geometry.RaycastingScene.INVALID_ID] = -1
        n = out["primitive_normals"].numpy()  # unit length (zero for misses)
        return {"t_hit": out["t_hit"].numpy(), "prim": prim, "uv": out["primitive_uvs"].numpy(), "normal": n}

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """[K] bool: the rays hit anything (shadow test)."""
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        return self.scene.test_occlusions(self.o3d.core.Tensor(rays), nthreads=self.nthreads).numpy().astype(bool)

    def texcoords(self, prim: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Texture coordinates [K, 3] at hits: barycentric blend of the triangle's vertex coords."""
        tt = np.take(self.attrs.tri_tex, prim, axis=0)  # [K, 3, 3]: t0, t1 - t0, t2 - t0
        w = np.empty((len(prim), 3), dtype=np.float32)
        w[:, 0] = 1.0
        w[:, 1:] = uv
        return np.einsum("kj,kjc->kc", w, tt)


# ----------------------------------------------------------------------------- LiDAR


@dataclass(frozen=True)
class LidarSpec:
    """Spinning LiDAR at the LiDAR-frame origin.

    Attributes:
        elevations: [B] radians, top beam first (ring index = beam index).
        directions: [A * B, 3] float32 unit rays, azimuth-major (azimuth k = 2 pi k / A from +x).
        ring: [A * B] int64 ring index of each ray.
        max_range: metres.
    """

    elevations: np.ndarray
    directions: np.ndarray
    ring: np.ndarray
    max_range: float

    @classmethod
    def make(cls, beams: int, azimuth_steps: int, top_deg: float, bottom_deg: float, max_range: float) -> "LidarSpec":
        el = np.deg2rad(np.linspace(top_deg, bottom_deg, beams))
        az = np.arange(azimuth_steps) * (2.0 * math.pi / azimuth_steps)
        e, a = np.meshgrid(el, az)  # [A, B]
        d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
        ring = np.tile(np.arange(beams), azimuth_steps)
        return cls(el, d.astype(np.float32), ring.astype(np.int64), float(max_range))


def lane_markings(s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Painted markings at road coordinates (s along, d lateral; metres): (white, yellow) bool."""
    ad = np.abs(d)
    yellow = (ad > 0.1) & (ad < 0.25)
    dashed = (np.abs(ad - 3.5) < 0.075) & (np.mod(s, 9.0) < 3.0)
    edge = (ad > 6.6) & (ad < 6.75)
    return dashed | edge, yellow


def cast_lidar(scene: MeshScene, spec: LidarSpec) -> dict[str, np.ndarray]:
    """One LiDAR sweep from the origin of the scene's frame (instantaneous, no rolling shutter, no noise).

    Returns:
        points [P, 6] float32 in the ``unipad.data.points`` layout (x, y, z, intensity 0..255,
        time_lag = 0, ring), labels [P] int64 lidarseg, instances [P] int64 (0 = stuff). Rays that
        miss or exceed ``max_range`` give no point.
    """
    hit = scene.cast(np.zeros(3, np.float32), spec.directions)
    t = hit["t_hit"]
    keep = np.isfinite(t) & (t <= spec.max_range)
    prim = hit["prim"][keep]
    d = spec.directions[keep].astype(np.float64)
    xyz = d * t[keep, None].astype(np.float64)
    a = scene.attrs
    cos_inc = np.abs(np.sum(hit["normal"][keep] * d, axis=1))
    refl = a.reflect[prim].astype(np.float64)
    road = a.label[prim] == _DRIVEABLE
    if road.any():
        q = scene.texcoords(prim[road], hit["uv"][keep][road])
        white, yellow = lane_markings(q[:, 0], q[:, 1])
        refl[road] = np.where(white | yellow, LANE_MARKING_REFLECTIVITY, refl[road])
    intensity = np.clip(255.0 * refl * cos_inc, 0.0, 255.0)
    points = np.zeros((len(xyz), NUM_POINT_COLUMNS), dtype=np.float32)
    points[:, :3] = xyz
    points[:, INTENSITY] = intensity
    points[:, TIME_LAG] = 0.0
    points[:, RING] = spec.ring[keep]
    return {"points": points, "labels": a.label[prim].astype(np.int64), "instances": a.instance[prim].astype(np.int64)}


# ----------------------------------------------------------------------------- cameras


@dataclass(frozen=True)
class CameraRig:
    """Six pinhole cameras.

    Attributes:
        image_size: (H, W).
        intrinsics: [N, 3, 3] float64; cam2lidar: [N, 4, 4] float64 (OpenCV camera -> LiDAR);
        lidar2img: [N, 4, 4] float64 from ``unipad.geometry.make_lidar2img``.
    """

    image_size: tuple[int, int]
    intrinsics: np.ndarray
    cam2lidar: np.ndarray
    lidar2img: np.ndarray

    @classmethod
    def make(cls, image_size: Sequence[int], hfov_deg: float, back_hfov_deg: float) -> "CameraRig":
        H, W = (int(v) for v in image_size)
        Ks, Ts = [], []
        for name, yaw_deg, off in zip(CAMERA_NAMES, CAMERA_YAWS_DEG, CAMERA_OFFSETS):
            fov = back_hfov_deg if name == "CAM_BACK" else hfov_deg
            f = (W / 2.0) / math.tan(math.radians(fov) / 2.0)
            Ks.append(np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]]))
            y = math.radians(yaw_deg)
            fwd = np.array([math.cos(y), math.sin(y), 0.0])
            right = np.array([math.sin(y), -math.cos(y), 0.0])
            down = np.array([0.0, 0.0, -1.0])
            T = np.eye(4)
            T[:3, :3] = np.stack([right, down, fwd], axis=1)  # columns: camera axes in the LiDAR frame
            T[:3, 3] = off
            Ts.append(T)
        K, T = np.stack(Ks), np.stack(Ts)
        l2i = make_lidar2img(torch.from_numpy(K), torch.from_numpy(T)).numpy()
        return cls((H, W), K, T, l2i)

    def pixel_rays(self, cam: int) -> tuple[np.ndarray, np.ndarray]:
        """Rays through the pixel centres of camera ``cam``, LiDAR frame.

        Returns (origin [3] float64, directions [H * W, 3] float32 scaled so the camera-z
        component is 1, i.e. the hit distance along them is the camera z-depth), row-major (r, c).
        """
        H, W = self.image_size
        K = self.intrinsics[cam]
        R = self.cam2lidar[cam, :3, :3].astype(np.float32)
        u = ((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]).astype(np.float32)
        v = ((np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]).astype(np.float32)
        d = u[None, :, None] * R[:, 0] + v[:, None, None] * R[:, 1] + R[:, 2]  # [H, W, 3]
        return self.cam2lidar[cam, :3, 3], d.reshape(-1, 3)


def render_cameras(
    scene: MeshScene, rig: CameraRig, sun: np.ndarray, shadows: bool = True, max_rays_per_cast: int = 2_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Render all cameras.

    Args:
        sun: [3] unit vector towards the sun, LiDAR frame.
        max_rays_per_cast: cameras are rendered in groups of at most this many rays (at least
            one camera per group), which bounds memory at 1600 x 900.
    Returns:
        images [N, 3, H, W] uint8 and depth_maps [N, H, W] float32 camera z in metres (0 = sky).
    """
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
            rays[j * HW:(j + 1) * HW, :3], rays[j * HW:(j + 1) * HW, 3:] = rig.pixel_rays(cam)
        hit = scene.cast_rays(rays)
        t = hit["t_hit"]
        ok = np.isfinite(t)
        depth[c0:c0 + k] = np.where(ok, t, np.float32(0.0)).reshape(k, H, W)
        dirs = rays[:, 3:]
        unit = dirs / np.sqrt(np.einsum("ij,ij->i", dirs, dirs))[:, None]
        # shade every ray (misses have zero normals, so they are never lit), then paint the sky
        # over the misses: cheaper than gathering the hits when most rays hit something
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
    """Sky gradient [K, 3] by ray elevation, with a soft glow around the sun."""
    a = np.clip(unit_dirs[:, 2] * 2.5, 0.0, 1.0)[:, None] ** 0.7
    glow = np.clip(unit_dirs[:, 0] * sun[0] + unit_dirs[:, 1] * sun[1] + unit_dirs[:, 2] * sun[2], 0.0, 1.0) ** 64
    return SKY_HORIZON * (1 - a) + SKY_ZENITH * a + 0.35 * glow[:, None]


def shade_hits(
    scene: MeshScene, points: np.ndarray, unit: np.ndarray, prim: np.ndarray, uv: np.ndarray, normal: np.ndarray,
    sun: np.ndarray, shadows: bool
) -> np.ndarray:
    """Colour [K, 3] float32 of K camera hits at ``points`` [K, 3] seen along unit rays [K, 3]
    (albedo x texture x (ambient + Lambert x shadow))."""
    # face the normal towards the camera so the winding of a triangle never matters
    sign = np.where(np.einsum("ij,ij->i", normal, unit) > 0, np.float32(-1.0), np.float32(1.0))
    normal *= sign[:, None]
    q = scene.texcoords(prim, uv)
    colour = surface_colour(q, scene.attrs, prim, normal)
    lam = np.maximum(normal[:, 0] * sun[0] + normal[:, 1] * sun[1] + normal[:, 2] * sun[2], np.float32(0.0))
    if shadows:
        lit = np.flatnonzero(lam > 0)
        if len(lit):
            p = points[lit] + np.float32(2e-3) * normal[lit]
            lam[lit[scene.occluded(p, np.broadcast_to(sun, p.shape))]] = 0.0
    shade = np.float32(AMBIENT) + np.float32(0.08) * normal[:, 2] + np.float32(DIFFUSE) * lam
    colour *= shade[:, None]
    return colour


# ----------------------------------------------------------------------------- textures


def _hash(seed: np.ndarray, *coords: np.ndarray) -> np.ndarray:
    """Hash integer lattice coordinates (float arrays holding integers) + a per-triangle seed to [0, 1)."""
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
    """Smooth 2-D value noise in [0, 1] on the integer lattice (hashed corners, smoothstep blend)."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = _hash(seed, x0, y0), _hash(seed, x0 + 1, y0)
    c, d = _hash(seed, x0, y0 + 1), _hash(seed, x0 + 1, y0 + 1)
    return (a + (b - a) * sx) * (1 - sy) + (c + (d - c) * sx) * sy


def _frac(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x)


def surface_colour(q: np.ndarray, attrs: SurfaceAttributes, prim: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Textured albedo [K, 3] at hits with texture coordinates q [K, 3] and facing normals [K, 3]."""
    colour = attrs.albedo[prim].copy()
    tex = attrs.texture[prim]
    seed = attrs.seed[prim]
    q = q.astype(np.float32, copy=False)
    for tid in np.flatnonzero(np.bincount(tex, minlength=10)):
        m = np.flatnonzero(tex == tid)
        x, y, z, sd = q[m, 0], q[m, 1], q[m, 2], seed[m]
        alb = colour[m]
        if tid == TEX_PLAIN:
            f = 0.94 + 0.12 * value_noise(x * 2 + z, y * 2 - z, sd)
        elif tid == TEX_PAINT:
            f = 0.9 + 0.2 * value_noise((x + z) * 1.5, (y - z) * 1.5, sd)
        elif tid == TEX_ASPHALT:  # (s, d): grain + large patches + markings
            grain = _hash(sd, np.floor(x * 12), np.floor(y * 12)) - 0.5
            f = 0.78 + 0.3 * value_noise(x * 0.7, y * 0.7, sd) + 0.18 * grain
            white, yellow = lane_markings(x, y)
            alb = np.where(white[:, None], np.float32([0.92, 0.92, 0.9]), alb)
            alb = np.where(yellow[:, None], np.float32([0.9, 0.74, 0.18]), alb)
            f = np.where(white | yellow, 0.95 + 0.05 * f, f)
        elif tid == TEX_TILES:  # (s, d): 0.5 m paving slabs with dark joints
            fu, fv = _frac(x * 2), _frac(y * 2)
            joint = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) < 0.05
            f = np.where(joint, 0.62, 0.88 + 0.24 * _hash(sd, np.floor(x * 2), np.floor(y * 2)))
        elif tid == TEX_GRASS:  # world xy
            f = 0.6 + 0.5 * value_noise(x * 0.4, y * 0.4, sd) + 0.3 * (value_noise(x * 3, y * 3, sd + 7) - 0.5)
        elif tid == TEX_GRAVEL:
            f = 0.72 + 0.45 * _hash(sd, np.floor(x * 6), np.floor(y * 6))
        elif tid == TEX_FACADE:  # (along, depth, up) in the building's frame
            along, up = x + y, z
            fa, fu = _frac(along / 2.8), _frac(up / 3.2)
            window = (fa > 0.2) & (fa < 0.8) & (fu > 0.3) & (fu < 0.85) & (up > 1.2)
            row = np.floor(up / 0.3)
            bx = along / 0.6 + 0.5 * np.mod(row, 2)
            mortar = (_frac(up / 0.3) < 0.1) | (_frac(bx) < 0.06)
            f = np.where(mortar, 1.18, 0.82 + 0.3 * _hash(sd, np.floor(bx), row))
            lum = 0.6 + 0.9 * _hash(sd + 1, np.floor(along / 2.8), np.floor(up / 3.2))
            alb = np.where(window[:, None], np.float32([0.12, 0.16, 0.22]) * lum[:, None], alb)
            f = np.where(window, 1.0, f)
            roof = np.abs(normal[m, 2]) > 0.7
            f = np.where(roof, 0.75 + 0.2 * value_noise(x, y, sd), f)
            alb = np.where(roof[:, None], colour[m] * 0.8, alb)
        elif tid == TEX_FOLIAGE:
            leaves = _hash(sd, np.floor(x * 9), np.floor(z * 9)) - 0.5
            f = 0.5 + 0.8 * value_noise((x + z) * 2.5, (y - z) * 2.5, sd) + 0.2 * leaves
        elif tid == TEX_BARK:
            f = 0.7 + 0.45 * value_noise((x + y) * 12, z * 1.5, sd)
        elif tid == TEX_BANDS:  # white stripes (cones, striped barriers, track links)
            band = _frac((z + 0.5 * (x + y)) * 2.5) < 0.4
            alb = np.where(band[:, None], np.float32([0.92, 0.92, 0.92]), alb)
            f = np.ones_like(x)
        else:  # pragma: no cover
            raise ValueError(f"texture id {tid}: expected one of 0..9")
        colour[m] = alb * f[:, None]
    return colour
