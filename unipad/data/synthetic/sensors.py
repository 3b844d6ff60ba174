"""Sensors of the synthetic world: a spinning LiDAR and six pinhole cameras, by raycasting.

Frames: everything here is in the LiDAR frame of the current frame (x forward, y left,
z up, metres). Cameras use the OpenCV convention (x right, y down, z forward); pixel
(r, c) is sampled through its centre (c + 0.5, r + 0.5), so ``project_points`` of a hit
point returns exactly that pixel centre.

Camera colour = albedo (per triangle) x procedural texture (hashed value noise, tiles,
bricks and windows, lane markings ...; evaluated on interpolated texture coordinates so
textures stick to moving objects) x (ambient + Lambert(normal, sun) x shadow), and a sky
gradient where the ray hits nothing. LiDAR intensity = 255 x reflectivity x |cos incidence|.

Speed (6 x 1600 x 900 cameras are 8.6 M rays): one Open3D raycast per camera group, then shading in
chunks of ``SHADE_CHUNK`` rays so every temporary stays in the CPU cache; colours are channel first
([3, K]) and per-triangle data is gathered from channel-first copies (numpy is slow on [K, 3] broadcasts);
only hits are shaded and only lit hits cast shadow rays; the four corner hashes of the value noise share
their terms. The images are bit-identical to the plain whole-image numpy version that preceded it
(kept as a test reference in ``tests/unit/data/synthetic/reference_shading.py``).
"""
from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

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
    def from_mesh(cls, mesh: Any, vertex_offset: int = 0) -> SurfaceAttributes:
        """From a ``meshes.Mesh`` whose vertices will sit at ``vertex_offset`` in the scene."""
        vt = mesh.vert_tex[mesh.triangles].astype(np.float32).reshape(-1, 3, 3)
        tri_tex = np.stack([vt[:, 0], vt[:, 1] - vt[:, 0], vt[:, 2] - vt[:, 0]], axis=1)
        return cls(mesh.triangles + vertex_offset, tri_tex, mesh.tri_label, mesh.tri_instance, mesh.tri_albedo,
                   mesh.tri_texture, mesh.tri_reflect, mesh.tri_seed)

    @classmethod
    def concatenate(cls, parts: Sequence[SurfaceAttributes]) -> SurfaceAttributes:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("triangles", "tri_tex", "label", "instance", "albedo", "texture", "reflect", "seed")))

    # channel-first copies (made once per layout): shading gathers rows of them, which is much faster
    # than gathering [K, 3] blocks and keeps every per-hit array contiguous

    @functools.cached_property
    def albedo_planar(self) -> np.ndarray:
        """[3, T] float32 ``albedo`` transposed."""
        return np.ascontiguousarray(self.albedo.T, dtype=np.float32)

    @functools.cached_property
    def tri_tex_planar(self) -> np.ndarray:
        """[9, T] float32 ``tri_tex``: row 3 j + c is coordinate c of (t0, t1 - t0, t2 - t0)[j]."""
        return np.ascontiguousarray(self.tri_tex.reshape(-1, 9).T, dtype=np.float32)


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
        out = self.scene.cast_rays(self.o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32)),
                                   nthreads=self.nthreads)
        prim = out["primitive_ids"].numpy().astype(np.int64)
        prim[prim == self.o3d.t.geometry.RaycastingScene.INVALID_ID] = -1
        n = out["primitive_normals"].numpy()  # unit length (zero for misses)
        return {"t_hit": out["t_hit"].numpy(), "prim": prim, "uv": out["primitive_uvs"].numpy(), "normal": n}

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """[K] bool: the rays hit anything (shadow test)."""
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        return self.occluded_rays(rays)

    def occluded_rays(self, rays: np.ndarray) -> np.ndarray:
        """``occluded`` for a prepared float32 ray array [K, 6] (origin, direction)."""
        t = self.o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32))
        return self.scene.test_occlusions(t, nthreads=self.nthreads).numpy().view(bool)

    def texcoords(self, prim: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Texture coordinates [3, K] (channel first) at hits: barycentric blend t0 + u (t1 - t0) + v (t2 - t0)."""
        tt = np.take(self.attrs.tri_tex_planar, prim, axis=1)  # [9, K]
        return tt[0:3] + uv[:, 0] * tt[3:6] + uv[:, 1] * tt[6:9]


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
    def make(cls, beams: int, azimuth_steps: int, top_deg: float, bottom_deg: float, max_range: float) -> LidarSpec:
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
        white, yellow = lane_markings(q[0], q[1])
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
    def make(cls, image_size: Sequence[int], hfov_deg: float, back_hfov_deg: float) -> CameraRig:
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
        d = np.empty((H * W, 3), dtype=np.float32)
        self._fill_directions(cam, d)
        return self.cam2lidar[cam, :3, 3], d

    def _fill_directions(self, cam: int, out: np.ndarray) -> None:
        """Write ``pixel_rays(cam)``'s directions into ``out`` [H * W, 3] (a strided view is fine).

        Direction = u R0 + v R1 + R2 (u, v: the pixel's normalised image coordinates, R_j: the camera
        axes), built one LiDAR-frame component at a time on an [H, W] plane: contiguous, so fast."""
        H, W = self.image_size
        K = self.intrinsics[cam]
        R = self.cam2lidar[cam, :3, :3].astype(np.float32)
        u = ((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]).astype(np.float32)
        v = ((np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]).astype(np.float32)
        plane = np.empty((H, W), dtype=np.float32)
        for i in range(3):
            np.add((u * R[i, 0])[None, :], (v * R[i, 1])[:, None], out=plane)
            plane += R[i, 2]
            out[:, i] = plane.reshape(-1)

    def camera_rays(self, cams: Sequence[int], out: np.ndarray | None = None) -> np.ndarray:
        """[len(cams) * H * W, 6] float32 rays (origin, direction) of ``pixel_rays`` for each camera, in order
        (written into ``out`` when given: a buffer of at least that many rows, reused across calls)."""
        HW = self.image_size[0] * self.image_size[1]
        if out is None:
            out = np.empty((len(cams) * HW, 6), dtype=np.float32)
        rays = out[:len(cams) * HW]
        for j, cam in enumerate(cams):
            block = rays[j * HW:(j + 1) * HW]
            for c in range(3):  # per component: filling strided 1-D columns beats an [HW, 3] broadcast
                block[:, c] = self.cam2lidar[cam, c, 3]
            self._fill_directions(cam, block[:, 3:])
        return rays


SHADE_CHUNK = 1 << 15  # rays shaded per pass: the temporaries stay in the CPU cache


def render_cameras(
    scene: MeshScene, rig: CameraRig, sun: np.ndarray, shadows: bool = True, max_rays_per_cast: int = 2_000_000,
    semantics: bool = False,
) -> tuple[np.ndarray, ...]:
    """Render all cameras.

    Args:
        sun: [3] unit vector towards the sun, LiDAR frame.
        max_rays_per_cast: cameras are rendered in groups of at most this many rays (at least
            one camera per group), which bounds memory at 1600 x 900.
        semantics: also return the per-pixel class of the surface hit.
    Returns:
        images [N, 3, H, W] uint8 and depth_maps [N, H, W] float32 camera z in metres (0 = sky);
        with ``semantics`` also semantic_maps [N, H, W] uint8: the lidarseg class 1..16 of the hit
        surface, 0 = sky (no hit).
    """
    H, W = rig.image_size
    HW = H * W
    n = len(rig.intrinsics)
    images = np.empty((n, 3, HW), dtype=np.uint8)
    depth = np.empty((n, HW), dtype=np.float32)
    sun = np.asarray(sun, dtype=np.float32)
    per = max(1, int(max_rays_per_cast) // HW)
    buffer = np.empty((min(n, per) * HW, 6), dtype=np.float32)  # one ray buffer for every group
    labels = np.zeros((n, HW), dtype=np.uint8) if semantics else None
    for c0 in range(0, n, per):
        cams = range(c0, min(n, c0 + per))
        rays = rig.camera_rays(cams, buffer)
        hit = scene.cast_rays(rays)
        ok = np.isfinite(hit["t_hit"])
        for j, cam in enumerate(cams):
            depth[cam] = np.where(ok[j * HW:(j + 1) * HW], hit["t_hit"][j * HW:(j + 1) * HW], np.float32(0.0))
            if labels is not None:
                prim = hit["prim"][j * HW:(j + 1) * HW]
                hits = prim >= 0
                labels[cam, hits] = scene.attrs.label[prim[hits]]
            for s in range(0, HW, SHADE_CHUNK):
                sl = slice(j * HW + s, j * HW + min(HW, s + SHADE_CHUNK))
                images[cam, :, s:s + SHADE_CHUNK] = shade_rays(scene, rays[sl], ok[sl],
                                                               {key: v[sl] for key, v in hit.items()}, sun, shadows)
    if labels is not None:
        return images.reshape(n, 3, H, W), depth.reshape(n, H, W), labels.reshape(n, H, W)
    return images.reshape(n, 3, H, W), depth.reshape(n, H, W)


def shade_rays(
    scene: MeshScene, rays: np.ndarray, ok: np.ndarray, hit: dict[str, np.ndarray], sun: np.ndarray, shadows: bool,
) -> np.ndarray:
    """uint8 colours [3, K] (channel first) of K camera rays [K, 6] (origin, direction) with their
    ``MeshScene.cast`` results ``hit`` (``ok`` [K]: the ray hit something): shaded surfaces, and the sky
    where it missed."""
    hits = np.flatnonzero(ok)
    if len(hits) == len(rays):  # all hits (most chunks): no gathering
        rgb = shade_hits(scene, rays, hit["t_hit"], hit["prim"], hit["uv"], hit["normal"], sun, shadows)
    else:
        rgb = np.empty((3, len(rays)), dtype=np.float32)
    if 0 < len(hits) < len(rays):  # np.take: several times faster than fancy indexing on [K, n] arrays
        rgb[:, hits] = shade_hits(scene, *(np.take(a, hits, axis=0) for a in (
            rays, hit["t_hit"], hit["prim"], hit["uv"], hit["normal"])), sun, shadows)
    if len(hits) < len(rays):
        miss = np.flatnonzero(~ok)
        d = np.take(rays, miss, axis=0)[:, 3:]
        rgb[:, miss] = sky_colour(d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None], sun)
    np.minimum(rgb, np.float32(1.0), out=rgb)  # = np.clip(rgb, 0, 1), cheaper
    np.maximum(rgb, np.float32(0.0), out=rgb)
    rgb *= np.float32(255.0)
    rgb += np.float32(0.5)
    return rgb.astype(np.uint8)


def sky_colour(unit_dirs: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """Sky gradient [3, K] (channel first) by ray elevation [K, 3], with a soft glow around the sun."""
    a = np.clip(unit_dirs[:, 2] * 2.5, 0.0, 1.0) ** 0.7
    glow = np.clip(unit_dirs[:, 0] * sun[0] + unit_dirs[:, 1] * sun[1] + unit_dirs[:, 2] * sun[2], 0.0, 1.0) ** 64
    return SKY_HORIZON[:, None] * (1 - a) + SKY_ZENITH[:, None] * a + 0.35 * glow


def shadow_rays(rays: np.ndarray, t: np.ndarray, normal: np.ndarray, sun: np.ndarray, lit: np.ndarray) -> np.ndarray:
    """[L, 6] float32 rays towards the sun from the hits ``lit`` (indices into the K camera rays [K, 6], hit at
    ``t`` [K] on surfaces with facing normals [K, 3]), started 2 mm off the surface."""
    out = np.empty((len(lit), 6), dtype=np.float32)
    every = len(lit) == len(t)
    for c in range(3):  # one component at a time: 1-D arrays are much faster than [L, 3] broadcasts
        o, d, n = rays[:, c], rays[:, 3 + c], normal[:, c]
        if not every:
            o, d, n = o[lit], d[lit], n[lit]
        out[:, c] = o + d * (t if every else t[lit]) + np.float32(2e-3) * n
        out[:, 3 + c] = sun[c]
    return out


def shade_hits(
    scene: MeshScene, rays: np.ndarray, t: np.ndarray, prim: np.ndarray, uv: np.ndarray, normal: np.ndarray,
    sun: np.ndarray, shadows: bool
) -> np.ndarray:
    """Colour [3, K] float32 (channel first) of K camera rays [K, 6] (origin, direction) that hit the scene at
    distance ``t`` [K] (albedo x texture x (ambient + Lambert x shadow)); ``normal`` [K, 3] is flipped in place
    to face the camera, so the winding of a triangle never matters."""
    dirs = rays[:, 3:]
    normal[np.einsum("ij,ij->i", normal, dirs) > 0] *= np.float32(-1.0)
    q = scene.texcoords(prim, uv)
    colour = surface_colour(q, scene.attrs, prim, normal)
    lam = np.maximum(normal[:, 0] * sun[0] + normal[:, 1] * sun[1] + normal[:, 2] * sun[2], np.float32(0.0))
    if shadows:
        lit = np.flatnonzero(lam > 0)
        if len(lit):
            lam[lit[scene.occluded_rays(shadow_rays(rays, t, normal, sun, lit))]] = 0.0
    shade = np.float32(AMBIENT) + np.float32(0.08) * normal[:, 2] + np.float32(DIFFUSE) * lam
    colour *= shade
    return colour


# ----------------------------------------------------------------------------- textures


_HASH_SEED = np.uint32(0x9E3779B1)
_HASH_COORD = (np.uint32(0x85EBCA77), np.uint32(0xC2B2AE3D), np.uint32(0x27D4EB2F))


def _lattice(c: np.ndarray, k: int) -> np.ndarray:
    """Hash term of lattice coordinate ``c`` (float array holding integers) as coordinate number ``k``."""
    return c.astype(np.int32).view(np.uint32) * _HASH_COORD[k]


def _finish(h: np.ndarray) -> np.ndarray:
    """Avalanche the mixed uint32 keys ``h`` (in place) and map them to float32 [0, 1)."""
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    out = h.astype(np.float32)
    out *= np.float32(1.0 / 4294967296.0)
    return out


def _hash(seed: np.ndarray, *coords: np.ndarray) -> np.ndarray:
    """Hash integer lattice coordinates (float arrays holding integers) + a per-triangle seed to [0, 1)."""
    h = seed.astype(np.uint32) * _HASH_SEED
    for k, c in enumerate(coords):
        h ^= _lattice(c, k)
    return _finish(h)


def value_noise(x: np.ndarray, y: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1] on the integer lattice (hashed corners, smoothstep blend).

    The four corner hashes share their terms: the lattice term of x0 + 1 is that of x0 plus the
    coordinate's multiplier (uint32 arithmetic wraps), so each corner costs one XOR and the avalanche."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    hx0, hy0 = _lattice(x0, 0), _lattice(y0, 1)
    hx1, hy1 = hx0 + _HASH_COORD[0], hy0 + _HASH_COORD[1]
    hs = seed.astype(np.uint32) * _HASH_SEED
    row0, row1 = hs ^ hy0, hs ^ hy1
    a, b = _finish(row0 ^ hx0), _finish(row0 ^ hx1)
    c, d = _finish(row1 ^ hx0), _finish(row1 ^ hx1)
    return (a + (b - a) * sx) * (1 - sy) + (c + (d - c) * sx) * sy


def _frac(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x)


def surface_colour(q: np.ndarray, attrs: SurfaceAttributes, prim: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Textured albedo [3, K] (channel first) at hits with texture coordinates q [3, K] and facing normals [K, 3]."""
    colour = np.take(attrs.albedo_planar, prim, axis=1)
    tex = np.take(attrs.texture, prim)
    seed = np.take(attrs.seed, prim)
    q = q.astype(np.float32, copy=False)
    for tid in np.flatnonzero(np.bincount(tex, minlength=10)):
        m = np.flatnonzero(tex == tid)
        if len(m) == len(tex):  # one texture: work on views
            m = slice(None)
        x, y, z, sd = q[0, m], q[1, m], q[2, m], seed[m]
        base = colour[:, m]
        alb = base
        if tid == TEX_PLAIN:
            f = 0.94 + 0.12 * value_noise(x * 2 + z, y * 2 - z, sd)
        elif tid == TEX_PAINT:
            f = 0.9 + 0.2 * value_noise((x + z) * 1.5, (y - z) * 1.5, sd)
        elif tid == TEX_ASPHALT:  # (s, d): grain + large patches + markings
            grain = _hash(sd, np.floor(x * 12), np.floor(y * 12)) - 0.5
            f = 0.78 + 0.3 * value_noise(x * 0.7, y * 0.7, sd) + 0.18 * grain
            white, yellow = lane_markings(x, y)
            alb = np.where(white, np.float32([0.92, 0.92, 0.9])[:, None], alb)
            alb = np.where(yellow, np.float32([0.9, 0.74, 0.18])[:, None], alb)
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
            alb = np.where(window, np.float32([0.12, 0.16, 0.22])[:, None] * lum, alb)
            f = np.where(window, 1.0, f)
            roof = np.flatnonzero(np.abs(normal[m, 2]) > 0.7)
            f[roof] = 0.75 + 0.2 * value_noise(x[roof], y[roof], sd[roof])
            alb[:, roof] = base[:, roof] * 0.8
        elif tid == TEX_FOLIAGE:
            leaves = _hash(sd, np.floor(x * 9), np.floor(z * 9)) - 0.5
            f = 0.5 + 0.8 * value_noise((x + z) * 2.5, (y - z) * 2.5, sd) + 0.2 * leaves
        elif tid == TEX_BARK:
            f = 0.7 + 0.45 * value_noise((x + y) * 12, z * 1.5, sd)
        elif tid == TEX_BANDS:  # white stripes (cones, striped barriers, track links)
            band = _frac((z + 0.5 * (x + y)) * 2.5) < 0.4
            alb = np.where(band, np.float32([0.92, 0.92, 0.92])[:, None], alb)
            f = np.ones_like(x)
        else:  # pragma: no cover
            raise ValueError(f"texture id {tid}: expected one of 0..9")
        colour[:, m] = alb * f
    return colour
