"""Sensors of the synthetic world: a spinning LiDAR and six pinhole cameras, by raycasting.

Frames: everything here is in the LiDAR frame of the current frame (x forward, y left,
z up, metres). Cameras use the OpenCV convention (x right, y down, z forward); pixel
(r, c) is sampled through its centre (c + 0.5, r + 0.5), so ``project_points`` of a hit
point returns exactly that pixel centre.

Camera colour = albedo (per triangle) x procedural texture (hashed value noise, tiles,
bricks and windows, lane markings ...; evaluated on interpolated texture coordinates so
textures stick to moving objects) x (ambient + Lambert(normal, sun) x shadow), and a sky
gradient where the ray hits nothing. LiDAR intensity = 255 x reflectivity x |cos incidence|.

Speed (6 x 1600 x 900 cameras are 8.6 M rays). Two raycasters (``render_cameras(raycaster=...)``,
``SyntheticWorld.camera_raycaster``): ``"open3d"`` casts the camera rays (one Open3D/Embree raycast per camera
group) and the shadow rays with Open3D; ``"raster"`` uses the compiled kernels at the end of this file: camera
rays by projection (each triangle's bounding box on the image, clipped at the camera plane and narrowed to a span
per row; the pixel rays there tested exactly in float64, the nearest hit kept), shadow rays against a grid of the
triangles across the sun direction (``SunGrid``). The two agree to float32 rounding (t, uv within ~1e-5) except
where two coincident surfaces tie (each raycaster picks one; ~0.1 % of a frame's pixels; measured in
``tests/unit/data/synthetic/test_raster_raycast.py`` and docs/benchmarks.md). Shading runs per camera in the
compiled kernels with the numpy code's float32 operation order, bit-identical to it; only hits are shaded and
only lit hits cast shadow rays. Without a C compiler (or with ``UNIPAD_NATIVE=0``) both raycasters are Open3D
and the shading is the numpy code below: chunks of ``SHADE_CHUNK`` rays so every temporary stays in the CPU
cache, channel-first colours ([3, K]) and per-triangle data gathered from channel-first copies (numpy is slow on
[K, 3] broadcasts), value-noise corner hashes that share their terms; it is bit-identical to the plain
whole-image numpy version that preceded it (kept as a test reference in
``tests/unit/data/synthetic/reference_shading.py``).
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch

from unipad.data.cameras import CAMERA_NAMES
from unipad.data.classes import SEG_INDEX
from unipad.data.open3d_import import import_open3d
from unipad.data.points import INTENSITY, NUM_POINT_COLUMNS, RING, TIME_LAG
from unipad.geometry import make_lidar2img
from unipad.ops.build_cache import LazyLibrary, load_library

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
        # the float32 mesh both raycasters see
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.triangles = np.ascontiguousarray(attrs.triangles, dtype=np.uint32)
        if len(attrs.triangles):
            self.scene.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles))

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


SHADE_CHUNK = 1 << 15  # rays shaded per pass (numpy shading): the temporaries stay in the CPU cache
RAYCASTERS = ("raster", "open3d")  # who casts the camera and shadow rays: the compiled kernels, Open3D


def render_cameras(
    scene: MeshScene, rig: CameraRig, sun: np.ndarray, shadows: bool = True, max_rays_per_cast: int = 2_000_000,
    semantics: bool = False, raycaster: str = "open3d",
) -> tuple[np.ndarray, ...]:
    """Render all cameras.

    Args:
        sun: [3] unit vector towards the sun, LiDAR frame.
        max_rays_per_cast: cameras are rendered in groups of at most this many rays (at least
            one camera per group), which bounds memory at 1600 x 900.
        semantics: also return the per-pixel class of the surface hit.
        raycaster: ``"open3d"`` or ``"raster"`` (``cast_cameras`` and ``SunGrid``; Open3D where the kernels
            cannot be built). The shading is compiled either way when the kernels are available (same values).
    Returns:
        images [N, 3, H, W] uint8 and depth_maps [N, H, W] float32 camera z in metres (0 = sky);
        with ``semantics`` also semantic_maps [N, H, W] uint8: the lidarseg class 1..16 of the hit
        surface, 0 = sky (no hit).
    """
    if raycaster not in RAYCASTERS:
        raise ValueError(f"raycaster={raycaster!r}: expected one of {RAYCASTERS}")
    native = KERNELS.available()
    raster = raycaster == "raster" and native
    sun = np.asarray(sun, dtype=np.float32)
    with contextlib.ExitStack() as stack:
        # raster: the shadow rays go to the compiled sun grid too, built once for the six cameras
        occluded = stack.enter_context(SunGrid(scene, sun)).occluded_rays if raster and shadows else None
        return _render(scene, rig, sun, shadows, max_rays_per_cast, semantics, raster, native, occluded)


def _render(scene: MeshScene, rig: CameraRig, sun: np.ndarray, shadows: bool, max_rays_per_cast: int,
            semantics: bool, raster: bool, native: bool, occluded: Callable | None) -> tuple[np.ndarray, ...]:
    """``render_cameras`` with the raycaster and the shading chosen (``raster``: ``cast_cameras`` for the camera
    rays; ``native``: ``shade_camera``, with ``occluded`` for the shadow rays, else the numpy ``shade_rays``)."""
    H, W = rig.image_size
    HW = H * W
    n = len(rig.intrinsics)
    images = np.empty((n, 3, HW), dtype=np.uint8)
    depth = np.empty((n, HW), dtype=np.float32)
    per = max(1, int(max_rays_per_cast) // HW)
    buffer = np.empty((min(n, per) * HW, 6), dtype=np.float32)  # one ray buffer for every group
    scratch = Scratch()  # and one set of hit and shading arrays
    labels = np.zeros((n, HW), dtype=np.uint8) if semantics else None
    for c0 in range(0, n, per):
        cams = range(c0, min(n, c0 + per))
        rays = rig.camera_rays(cams, buffer)
        hit = cast_cameras(scene, rig, cams, rays, scratch) if raster else scene.cast_rays(rays)
        ok = np.isfinite(hit["t_hit"])
        for j, cam in enumerate(cams):
            block = slice(j * HW, (j + 1) * HW)
            depth[cam] = np.where(ok[block], hit["t_hit"][block], np.float32(0.0))
            if labels is not None:
                prim = hit["prim"][block]
                hits = prim >= 0
                labels[cam, hits] = scene.attrs.label[prim[hits]]
            if native:
                shade_camera(scene, rays[block], ok[block], {k: v[block] for k, v in hit.items()}, sun, shadows,
                             occluded, scratch, out=images[cam])
                continue
            for s in range(0, HW, SHADE_CHUNK):
                sl = slice(j * HW + s, j * HW + min(HW, s + SHADE_CHUNK))
                images[cam, :, s:s + SHADE_CHUNK] = shade_rays(scene, rays[sl], ok[sl],
                                                               {key: v[sl] for key, v in hit.items()}, sun, shadows)
    if labels is not None:
        return images.reshape(n, 3, H, W), depth.reshape(n, H, W), labels.reshape(n, H, W)
    return images.reshape(n, 3, H, W), depth.reshape(n, H, W)


class Scratch:
    """Arrays reused by the cameras of one render: fresh ones cost a page fault per 4 KiB on first write
    (~0.1 s of a 900 x 1600 frame when every camera allocated its own)."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        """An uninitialised C-contiguous array (a view of the buffer ``name``; valid until its next ``get``)."""
        n = math.prod(shape)
        buf = self._arrays.get(name)
        if buf is None or buf.size < n or buf.dtype != dtype:
            buf = self._arrays[name] = np.empty(n, dtype=dtype)
        return buf[:n].reshape(shape)


def cast_cameras(scene: MeshScene, rig: CameraRig, cams: Sequence[int], rays: np.ndarray,
                 scratch: Scratch | None = None) -> dict[str, np.ndarray]:
    """``MeshScene.cast_rays`` of the pixel rays ``rays`` [len(cams) * H * W, 6] (``CameraRig.camera_rays(cams)``)
    by the compiled projection raycaster (one camera at a time, single-threaded): the same outputs, equal to
    Open3D's up to float32 rounding and the choice between coincident surfaces (arrays of ``scratch`` when
    given). Needs ``KERNELS.available()``."""
    H, W = rig.image_size
    HW = H * W
    k = len(rays)
    scratch = scratch or Scratch()
    out = {"t_hit": scratch.get("t_hit", (k,), np.float32), "prim": scratch.get("prim", (k,), np.int64),
           "uv": scratch.get("uv", (k, 2), np.float32), "normal": scratch.get("normal", (k, 3), np.float32)}
    zbuf = scratch.get("zbuf", (HW,), np.float64)
    for j, cam in enumerate(cams):
        block = np.ascontiguousarray(rays[j * HW:(j + 1) * HW])
        origin = block[0, :3].astype(np.float64)  # the rays' own float32 origin
        axes = np.ascontiguousarray(rig.cam2lidar[cam, :3, :3])
        K = rig.intrinsics[cam]
        hits = KERNELS.lib.cast_camera(
            _ptr(scene.vertices), _ptr(scene.triangles), len(scene.triangles), _ptr(origin), _ptr(axes),
            K[0, 0], K[1, 1], K[0, 2], K[1, 2], H, W, _ptr(block),
            *(_ptr(out[key][j * HW:(j + 1) * HW]) for key in ("t_hit", "prim", "uv", "normal")), _ptr(zbuf))
        if hits < 0:
            raise MemoryError(f"cast_cameras: no memory for the table of {len(scene.triangles)} triangles")
    return out


def shade_camera(
    scene: MeshScene, rays: np.ndarray, ok: np.ndarray, hit: dict[str, np.ndarray], sun: np.ndarray, shadows: bool,
    occluded: Callable | None = None, scratch: Scratch | None = None, out: np.ndarray | None = None,
) -> np.ndarray:
    """``shade_rays`` in the compiled kernels, for any number of rays (one camera at a time): uint8 [3, K]
    (written into ``out`` when given), bit-identical to it with the same ``occluded`` (the shadow test of
    [L, 6] rays; default ``scene.occluded_rays``). ``hit["normal"]`` is flipped in place to face the camera.
    Needs ``KERNELS.available()``."""
    lib, a = KERNELS.lib, scene.attrs
    k = len(rays)
    rays, ok = np.ascontiguousarray(rays, np.float32), np.ascontiguousarray(ok, bool)
    sun = np.ascontiguousarray(sun, np.float32)
    t, uv = np.ascontiguousarray(hit["t_hit"], np.float32), np.ascontiguousarray(hit["uv"], np.float32)
    prim = np.ascontiguousarray(hit["prim"], np.int64)
    normal = hit["normal"]
    if not (normal.flags.c_contiguous and normal.dtype == np.float32):
        normal = hit["normal"] = np.ascontiguousarray(normal, np.float32)
    scratch = scratch or Scratch()
    lam = scratch.get("lam", (k,), np.float32)
    lit = scratch.get("lit", (k if shadows else 0,), np.int64)
    shadow = scratch.get("shadow", (len(lit), 6), np.float32)
    n_lit = lib.shade_prepare(_ptr(rays), _ptr(t), _ptr(ok), _ptr(normal), _ptr(sun), k, _ptr(lam), _ptr(lit),
                              _ptr(shadow) if shadows else None)
    if n_lit:
        lam[lit[:n_lit][(occluded or scene.occluded_rays)(shadow[:n_lit])]] = 0.0
    rgb = np.empty((3, k), dtype=np.uint8) if out is None else out
    texture, seed = (np.ascontiguousarray(v, np.int64) for v in (a.texture, a.seed))
    bad = lib.shade_surface(_ptr(uv), _ptr(prim), _ptr(ok), _ptr(normal), _ptr(lam), k, _ptr(a.tri_tex_planar),
                            _ptr(a.albedo_planar), _ptr(texture), _ptr(seed), len(texture), AMBIENT, DIFFUSE, _ptr(rgb))
    if bad:
        raise ValueError(f"texture ids {sorted(set(np.unique(texture).tolist()) - set(range(10)))}: expected 0..9")
    miss = np.flatnonzero(~ok)
    if len(miss):
        d = np.take(rays, miss, axis=0)[:, 3:]
        rgb[:, miss] = _to_uint8(sky_colour(d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None], sun))
    return rgb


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
    return _to_uint8(rgb)


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    """float32 colours in [0, 1] (clipped here, in place) to uint8 levels, rounded to nearest."""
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


# ----------------------------------------------------------------------------- compiled kernels

def _load_kernels() -> ctypes.CDLL:
    """Build (once per user, cached by ``unipad.ops.build_cache.load_library``) and load ``_KERNEL_SOURCE``.
    No FP contraction: the shading must round exactly as the numpy float32 code does."""
    with tempfile.TemporaryDirectory(prefix="unipad-synthetic-") as tmp:
        source = Path(tmp) / "synthetic_camera_kernels.c"
        source.write_text(_KERNEL_SOURCE)
        lib = load_library(source, ("-ffp-contract=off", "-fno-fast-math"))
    p, i64, f64, f32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double, ctypes.c_float
    lib.cast_camera.argtypes = [p, p, i64, p, p, f64, f64, f64, f64, i64, i64, p, p, p, p, p, p]
    lib.cast_camera.restype = i64
    lib.shade_prepare.argtypes = [p, p, p, p, p, i64, p, p, p]
    lib.shade_prepare.restype = i64
    lib.shade_surface.argtypes = [p, p, p, p, p, i64, p, p, p, p, i64, f32, f32, p]
    lib.shade_surface.restype = ctypes.c_int
    lib.sun_grid_new.argtypes = [p, p, i64, p, f64]
    lib.sun_grid_new.restype = p
    lib.sun_grid_occluded.argtypes = [p, p, i64, p]
    lib.sun_grid_occluded.restype = None
    lib.sun_grid_free.argtypes = [p]
    lib.sun_grid_free.restype = None
    return lib


class SunGrid:
    """Compiled occlusion test of rays towards one direction (``sun`` [3], LiDAR frame) on a scene's triangles:
    the triangles binned in a 2-D grid across the direction, highest first per cell (``sun_grid_new`` in the
    kernels). Same results as ``MeshScene.occluded_rays`` up to float rounding (rays grazing an edge). Use as a
    context manager (frees the grid). Needs ``KERNELS.available()``."""

    CELLS_PER_TRIANGLE = 4.0  # grid cells per triangle: fewer lists to scan vs a longer build

    def __init__(self, scene: MeshScene, sun: np.ndarray) -> None:
        self.sun = np.ascontiguousarray(sun, dtype=np.float32)
        if self.sun.shape != (3,) or not np.isfinite(self.sun).all() or not self.sun.any():
            raise ValueError(f"sun={sun!r}: expected a finite non-zero direction [3]")
        self.handle = KERNELS.lib.sun_grid_new(_ptr(scene.vertices), _ptr(scene.triangles), len(scene.triangles),
                                               _ptr(self.sun), self.CELLS_PER_TRIANGLE)
        if not self.handle:
            raise MemoryError(f"SunGrid: no memory for the grid of {len(scene.triangles)} triangles")

    def occluded_rays(self, rays: np.ndarray) -> np.ndarray:
        """[L] bool: the rays [L, 6] from their origins towards the grid's direction (their own directions are
        not read) hit a triangle at t > 0."""
        if not self.handle:
            raise ValueError("SunGrid.occluded_rays: the grid is closed")
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        out = np.empty(len(rays), dtype=bool)
        KERNELS.lib.sun_grid_occluded(self.handle, _ptr(rays), len(rays), _ptr(out))
        return out

    def close(self) -> None:
        if self.handle:
            KERNELS.lib.sun_grid_free(self.handle)
            self.handle = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# built on first use; without a C compiler the cameras use Open3D and the numpy shading (``UNIPAD_NATIVE=0``: too)
KERNELS = LazyLibrary(_load_kernels, "compiled synthetic-camera kernels (Open3D raycast + numpy shading instead)")


def _ptr(a: np.ndarray) -> int:
    """Address of a C-contiguous array's data."""
    if not a.flags.c_contiguous:
        raise ValueError(f"array of shape {a.shape}: the compiled kernels need C-contiguous arrays")
    return a.ctypes.data


# the kernels (plain C99, no headers beyond libc): built by _load_kernels
_KERNEL_SOURCE = r"""
/* Camera kernels of the synthetic world (plain C; loaded through ctypes by unipad.data.synthetic.sensors).
 *
 * cast_camera: first hits of one pinhole camera's pixel rays on a triangle soup, by projecting every
 *   triangle's bounding box onto the image (clipped at the camera plane, narrowed to a span per row) and
 *   testing the pixel rays there (ray/triangle test in float64, Moeller-Trumbore written as three dot
 *   products with the ray direction, nearest hit kept; ties keep the first triangle).
 * shade_prepare / shade_surface: the float32 shading of sensors.shade_hits / surface_colour, per hit, in the
 *   same operation order as the numpy code (bit-identical: build without FP contraction, no fast-math).
 * sun_grid_*: shadow rays (all towards the sun) against the triangles binned in a grid across the sun direction.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#define ZNEAR 1e-4 /* m: triangle parts nearer the camera plane are clipped off before the bounding box */

typedef struct {
    double a[3], b[3], n[3], tn; /* det = D.n, u det = D.a, v det = D.b, t det = tn (signs folded: tn > 0) */
    float unit[3];               /* unit (v1 - v0) x (v2 - v0) */
} Tri;

static inline double dot3(const double *x, const double *y) { return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]; }

static inline void cross3(const double *x, const double *y, double *out) {
    out[0] = x[1] * y[2] - x[2] * y[1];
    out[1] = x[2] * y[0] - x[0] * y[2];
    out[2] = x[0] * y[1] - x[1] * y[0];
}

/* Pixel bounding box [c0, c1] x [r0, r1] of the triangle (camera-frame vertices q) clipped to z >= ZNEAR,
 * one pixel of margin; 0 where nothing is in front of the camera or in the image. */
static int pixel_box(double q[3][3], double fx, double fy, double cx, double cy, int64_t H, int64_t W,
                     int64_t *c0, int64_t *c1, int64_t *r0, int64_t *r1) {
    double poly[4][3];
    int m = 0;
    for (int i = 0; i < 3; ++i) { /* Sutherland-Hodgman against z = ZNEAR */
        const double *p = q[i], *s = q[(i + 1) % 3];
        int pin = p[2] >= ZNEAR, sin_ = s[2] >= ZNEAR;
        if (pin) {
            poly[m][0] = p[0]; poly[m][1] = p[1]; poly[m][2] = p[2]; ++m;
        }
        if (pin != sin_) {
            double w = (ZNEAR - p[2]) / (s[2] - p[2]);
            poly[m][0] = p[0] + w * (s[0] - p[0]);
            poly[m][1] = p[1] + w * (s[1] - p[1]);
            poly[m][2] = ZNEAR;
            ++m;
        }
    }
    if (m == 0) return 0;
    double xmin = INFINITY, xmax = -INFINITY, ymin = INFINITY, ymax = -INFINITY;
    for (int i = 0; i < m; ++i) {
        double x = fx * poly[i][0] / poly[i][2] + cx, y = fy * poly[i][1] / poly[i][2] + cy;
        if (x < xmin) xmin = x;
        if (x > xmax) xmax = x;
        if (y < ymin) ymin = y;
        if (y > ymax) ymax = y;
    }
    /* pixel c is sampled at x = c + 0.5 */
    xmin = floor(xmin - 0.5) - 1.0; ymin = floor(ymin - 0.5) - 1.0;
    xmax = ceil(xmax - 0.5) + 1.0; ymax = ceil(ymax - 0.5) + 1.0;
    if (xmin < 0.0) xmin = 0.0;
    if (ymin < 0.0) ymin = 0.0;
    if (xmax > (double)(W - 1)) xmax = (double)(W - 1);
    if (ymax > (double)(H - 1)) ymax = (double)(H - 1);
    if (!(xmin <= xmax && ymin <= ymax)) return 0;
    *c0 = (int64_t)xmin; *c1 = (int64_t)xmax; *r0 = (int64_t)ymin; *r1 = (int64_t)ymax;
    return 1;
}

/* Narrow the columns [*lo, *hi] of a row to where the linear function with values f0 at column c0 and f1 at c1
 * (c1 > c0) is >= 0 (callers add a tolerance to f and a pixel of margin to the result). */
static inline void clip_span(double f0, double f1, double c0, double c1, double *lo, double *hi) {
    if (f0 >= 0 && f1 >= 0) return;
    if (f0 < 0 && f1 < 0) { *lo = 1.0; *hi = 0.0; return; }
    const double cz = c0 + (c1 - c0) * (f0 / (f0 - f1));
    if (f0 < 0) { if (cz > *lo) *lo = cz; }
    else if (cz < *hi) *hi = cz;
}

/* First hits of the H x W pixel rays (rays [H W, 6] float32: origin, direction; row-major) of a camera at
 * origin o (the rays' float32 origin), camera axes rot (row-major 3 x 3, column j = axis j in the scene frame)
 * and intrinsics (fx, fy, cx, cy) on the triangles (verts [V, 3] float32, tris [T, 3] uint32).
 * Writes t_hit [HW] (inf = miss), prim [HW] (-1 = miss), uv [HW, 2] (barycentric weights of vertices 1, 2;
 * 0 on misses) and normal [HW, 3] (unit (v1 - v0) x (v2 - v0); 0 on misses). zbuf: [HW] float64 scratch.
 * Returns -1 where the triangle table could not be allocated, else the number of hits. */
int64_t cast_camera(const float *verts, const uint32_t *tris, int64_t T, const double *o, const double *rot,
                    double fx, double fy, double cx, double cy, int64_t H, int64_t W, const float *rays,
                    float *t_hit, int64_t *prim, float *uv, float *normal, double *zbuf) {
    const int64_t HW = H * W;
    Tri *tab = (Tri *)malloc(sizeof(Tri) * (size_t)(T > 0 ? T : 1));
    if (!tab) return -1;
    for (int64_t p = 0; p < HW; ++p) { zbuf[p] = INFINITY; prim[p] = -1; }
    for (int64_t k = 0; k < T; ++k) {
        double v[3][3], q[3][3];
        for (int i = 0; i < 3; ++i) {
            const float *src = verts + 3 * (int64_t)tris[3 * k + i];
            for (int j = 0; j < 3; ++j) v[i][j] = (double)src[j];
            double d[3] = {v[i][0] - o[0], v[i][1] - o[1], v[i][2] - o[2]};
            for (int j = 0; j < 3; ++j) q[i][j] = rot[0 * 3 + j] * d[0] + rot[1 * 3 + j] * d[1] + rot[2 * 3 + j] * d[2];
        }
        Tri *t = tab + k;
        double e1[3], e2[3], s[3];
        for (int j = 0; j < 3; ++j) { e1[j] = v[1][j] - v[0][j]; e2[j] = v[2][j] - v[0][j]; s[j] = o[j] - v[0][j]; }
        cross3(e2, s, t->a);
        cross3(s, e1, t->b);
        cross3(e2, e1, t->n);
        t->tn = dot3(e2, t->b);
        if (t->tn < 0) { /* fold the sign so a hit in front has det > 0 */
            for (int j = 0; j < 3; ++j) { t->a[j] = -t->a[j]; t->b[j] = -t->b[j]; t->n[j] = -t->n[j]; }
            t->tn = -t->tn;
        }
        double ng[3];
        cross3(e1, e2, ng);
        const double len = sqrt(dot3(ng, ng));
        for (int j = 0; j < 3; ++j) t->unit[j] = (float)(ng[j] / len);
        int64_t c0, c1, r0, r1;
        if (!(t->tn > 0) || !pixel_box(q, fx, fy, cx, cy, H, W, &c0, &c1, &r0, &r1)) continue;
        const double a0 = t->a[0], a1 = t->a[1], a2 = t->a[2], b0 = t->b[0], b1 = t->b[1], b2 = t->b[2];
        const double n0 = t->n[0], n1 = t->n[1], n2 = t->n[2], tn = t->tn;
        const double m[3] = {n0 - a0 - b0, n1 - a1 - b1, n2 - a2 - b2}; /* det - U - V = D.m */
        /* per-row spans: det, U, V and det - U - V are linear along a row up to float32 rounding of the
         * directions (~1e-7 relative), so each row's candidates are where all four are >= -tol, +- 1 pixel */
        const double tol = 1e-5 * (sqrt(dot3(t->n, t->n)) + sqrt(dot3(t->a, t->a)) + sqrt(dot3(t->b, t->b)));
        for (int64_t r = r0; r <= r1; ++r) {
            int64_t cl = c0, ch = c1;
            if (c1 > c0) {
                const float *fa = rays + 6 * (r * W + c0) + 3, *fb = rays + 6 * (r * W + c1) + 3;
                const double da[3] = {fa[0], fa[1], fa[2]}, db[3] = {fb[0], fb[1], fb[2]};
                double lo = (double)c0, hi = (double)c1;
                clip_span(dot3(da, t->n) + tol, dot3(db, t->n) + tol, (double)c0, (double)c1, &lo, &hi);
                clip_span(dot3(da, t->a) + tol, dot3(db, t->a) + tol, (double)c0, (double)c1, &lo, &hi);
                clip_span(dot3(da, t->b) + tol, dot3(db, t->b) + tol, (double)c0, (double)c1, &lo, &hi);
                clip_span(dot3(da, m) + tol, dot3(db, m) + tol, (double)c0, (double)c1, &lo, &hi);
                if (!(lo <= hi)) continue;
                lo = floor(lo) - 1.0; hi = ceil(hi) + 1.0;
                if (lo > cl) cl = (int64_t)lo;
                if (hi < ch) ch = (int64_t)hi;
            }
            const float *ray = rays + 6 * (r * W + cl) + 3;
            double *z = zbuf + r * W;
            int64_t *pr = prim + r * W;
            for (int64_t c = cl; c <= ch; ++c, ray += 6) {
                const double d0 = ray[0], d1 = ray[1], d2 = ray[2];
                const double det = d0 * n0 + d1 * n1 + d2 * n2;
                if (!(det > 0)) continue;
                const double U = d0 * a0 + d1 * a1 + d2 * a2, V = d0 * b0 + d1 * b1 + d2 * b2;
                if (U < 0 || V < 0 || U + V > det) continue;
                const double tt = tn / det;
                if (tt < z[c]) { z[c] = tt; pr[c] = k; }
            }
        }
    }
    int64_t hits = 0;
    for (int64_t p = 0; p < HW; ++p) {
        const int64_t k = prim[p];
        if (k < 0) {
            t_hit[p] = INFINITY;
            uv[2 * p] = uv[2 * p + 1] = 0.0f;
            normal[3 * p] = normal[3 * p + 1] = normal[3 * p + 2] = 0.0f;
            continue;
        }
        ++hits;
        const Tri *t = tab + k;
        const double d[3] = {rays[6 * p + 3], rays[6 * p + 4], rays[6 * p + 5]};
        const double det = dot3(d, t->n);
        t_hit[p] = (float)zbuf[p];
        uv[2 * p] = (float)(dot3(d, t->a) / det);
        uv[2 * p + 1] = (float)(dot3(d, t->b) / det);
        for (int j = 0; j < 3; ++j) normal[3 * p + j] = t->unit[j];
    }
    free(tab);
    return hits;
}

/* ------------------------------------------------------------------------------------------- shading */

#define HASH_SEED 0x9E3779B1u
static const uint32_t HASH_COORD[3] = {0x85EBCA77u, 0xC2B2AE3Du, 0x27D4EB2Fu};

static inline float finish(uint32_t h) {
    h ^= h >> 15;
    h *= 0x2C1B3C6Du;
    h ^= h >> 12;
    h *= 0x297A2D39u;
    h ^= h >> 15;
    return (float)h * (float)(1.0 / 4294967296.0);
}

static inline uint32_t lattice(float c, int k) { return (uint32_t)(int32_t)c * HASH_COORD[k]; }

static inline float hash2(int64_t seed, float c0, float c1) {
    uint32_t h = (uint32_t)seed * HASH_SEED;
    h ^= lattice(c0, 0);
    h ^= lattice(c1, 1);
    return finish(h);
}

static inline float value_noise(float x, float y, int64_t seed) {
    const float x0 = floorf(x), y0 = floorf(y);
    const float fx = x - x0, fy = y - y0;
    const float sx = fx * fx * (3.0f - 2.0f * fx), sy = fy * fy * (3.0f - 2.0f * fy);
    const uint32_t hx0 = lattice(x0, 0), hy0 = lattice(y0, 1);
    const uint32_t hx1 = hx0 + HASH_COORD[0], hy1 = hy0 + HASH_COORD[1];
    const uint32_t hs = (uint32_t)seed * HASH_SEED;
    const uint32_t row0 = hs ^ hy0, row1 = hs ^ hy1;
    const float a = finish(row0 ^ hx0), b = finish(row0 ^ hx1), c = finish(row1 ^ hx0), d = finish(row1 ^ hx1);
    return (a + (b - a) * sx) * (1.0f - sy) + (c + (d - c) * sx) * sy;
}

static inline float frac(float x) { return x - floorf(x); }

static inline float minf(float a, float b) { return a < b ? a : b; }
static inline float maxf(float a, float b) { return a > b ? a : b; }

/* numpy's float32 remainder (the sign of the divisor) */
static inline float py_mod(float a, float b) {
    float m = fmodf(a, b);
    if (m != 0.0f) {
        if ((b < 0.0f) != (m < 0.0f)) m += b;
    } else {
        m = copysignf(0.0f, b);
    }
    return m;
}

/* Facing normals, Lambert term and shadow rays of K hits (rays [K, 6] camera rays, t [K], normal [K, 3]
 * flipped in place to face the camera, sun [3]): lam [K]; for each hit with lam > 0, its index into lit and
 * its shadow ray (hit point + 2 mm along the normal, towards the sun) into shadow [L, 6] when shadow is not
 * NULL. Only rows with ok[i] != 0 are hits (the others get lam 0). Returns L. */
int64_t shade_prepare(const float *rays, const float *t, const uint8_t *ok, float *normal, const float *sun,
                      int64_t K, float *lam, int64_t *lit, float *shadow) {
    int64_t L = 0;
    for (int64_t i = 0; i < K; ++i) {
        if (!ok[i]) { lam[i] = 0.0f; continue; }
        float *n = normal + 3 * i;
        const float *r = rays + 6 * i;
        float facing = 0.0f;
        facing = facing + n[0] * r[3];
        facing = facing + n[1] * r[4];
        facing = facing + n[2] * r[5];
        if (facing > 0.0f) { n[0] *= -1.0f; n[1] *= -1.0f; n[2] *= -1.0f; }
        float l = n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2];
        l = l > 0.0f ? l : 0.0f;
        lam[i] = l;
        if (l > 0.0f && shadow) {
            float *s = shadow + 6 * L;
            for (int c = 0; c < 3; ++c) {
                s[c] = r[c] + r[3 + c] * t[i] + 2e-3f * n[c];
                s[3 + c] = sun[c];
            }
            lit[L++] = i;
        }
    }
    return L;
}

enum { TEX_PLAIN, TEX_PAINT, TEX_ASPHALT, TEX_TILES, TEX_GRASS, TEX_GRAVEL, TEX_FACADE, TEX_FOLIAGE, TEX_BARK,
       TEX_BANDS };

/* uint8 colours rgb [3, K] (channel first) of the hits (ok[i] != 0; other columns untouched): texture
 * coordinates from tri_tex [9, T] (rows t0, t1 - t0, t2 - t0) and uv [K, 2], albedo [3, T] x procedural
 * texture (texture [T], seed [T]) x (ambient + 0.08 n_z + diffuse x lam), clipped to [0, 1], x 255 + 0.5,
 * truncated. Returns -1 on an unknown texture id, else 0. */
int shade_surface(const float *uv, const int64_t *prim, const uint8_t *ok, const float *normal, const float *lam,
                  int64_t K, const float *tri_tex, const float *albedo, const int64_t *texture, const int64_t *seed,
                  int64_t T, float ambient, float diffuse, uint8_t *rgb) {
    for (int64_t i = 0; i < K; ++i) {
        if (!ok[i]) continue;
        const int64_t k = prim[i];
        const float u = uv[2 * i], v = uv[2 * i + 1];
        const float x = tri_tex[0 * T + k] + u * tri_tex[3 * T + k] + v * tri_tex[6 * T + k];
        const float y = tri_tex[1 * T + k] + u * tri_tex[4 * T + k] + v * tri_tex[7 * T + k];
        const float z = tri_tex[2 * T + k] + u * tri_tex[5 * T + k] + v * tri_tex[8 * T + k];
        const int64_t sd = seed[k];
        float alb[3] = {albedo[k], albedo[T + k], albedo[2 * T + k]};
        float f;
        switch (texture[k]) {
        case TEX_PLAIN:
            f = 0.94f + 0.12f * value_noise(x * 2.0f + z, y * 2.0f - z, sd);
            break;
        case TEX_PAINT:
            f = 0.9f + 0.2f * value_noise((x + z) * 1.5f, (y - z) * 1.5f, sd);
            break;
        case TEX_ASPHALT: {
            const float grain = hash2(sd, floorf(x * 12.0f), floorf(y * 12.0f)) - 0.5f;
            f = 0.78f + 0.3f * value_noise(x * 0.7f, y * 0.7f, sd) + 0.18f * grain;
            const float ad = fabsf(y);
            const int yellow = (ad > 0.1f) & (ad < 0.25f);
            const int dashed = (fabsf(ad - 3.5f) < 0.075f) & (py_mod(x, 9.0f) < 3.0f);
            const int white = dashed | ((ad > 6.6f) & (ad < 6.75f));
            if (yellow) {
                alb[0] = 0.9f; alb[1] = 0.74f; alb[2] = 0.18f;
            } else if (white) {
                alb[0] = 0.92f; alb[1] = 0.92f; alb[2] = 0.9f;
            }
            if (white | yellow) f = 0.95f + 0.05f * f;
            break;
        }
        case TEX_TILES: {
            const float fu = frac(x * 2.0f), fv = frac(y * 2.0f);
            const float m1 = minf(fu, 1.0f - fu), m2 = minf(fv, 1.0f - fv);
            const int joint = minf(m1, m2) < 0.05f;
            f = joint ? 0.62f : 0.88f + 0.24f * hash2(sd, floorf(x * 2.0f), floorf(y * 2.0f));
            break;
        }
        case TEX_GRASS:
            f = 0.6f + 0.5f * value_noise(x * 0.4f, y * 0.4f, sd) +
                0.3f * (value_noise(x * 3.0f, y * 3.0f, sd + 7) - 0.5f);
            break;
        case TEX_GRAVEL:
            f = 0.72f + 0.45f * hash2(sd, floorf(x * 6.0f), floorf(y * 6.0f));
            break;
        case TEX_FACADE: {
            const float along = x + y, up = z;
            if (fabsf(normal[3 * i + 2]) > 0.7f) { /* roof */
                f = 0.75f + 0.2f * value_noise(x, y, sd);
                alb[0] *= 0.8f; alb[1] *= 0.8f; alb[2] *= 0.8f;
                break;
            }
            const float fa = frac(along / 2.8f), fu = frac(up / 3.2f);
            const int window = (fa > 0.2f) & (fa < 0.8f) & (fu > 0.3f) & (fu < 0.85f) & (up > 1.2f);
            if (window) {
                const float lum = 0.6f + 0.9f * hash2(sd + 1, floorf(along / 2.8f), floorf(up / 3.2f));
                alb[0] = 0.12f * lum; alb[1] = 0.16f * lum; alb[2] = 0.22f * lum;
                f = 1.0f;
                break;
            }
            const float row = floorf(up / 0.3f);
            const float bx = along / 0.6f + 0.5f * py_mod(row, 2.0f);
            const int mortar = (frac(up / 0.3f) < 0.1f) | (frac(bx) < 0.06f);
            f = mortar ? 1.18f : 0.82f + 0.3f * hash2(sd, floorf(bx), row);
            break;
        }
        case TEX_FOLIAGE: {
            const float leaves = hash2(sd, floorf(x * 9.0f), floorf(z * 9.0f)) - 0.5f;
            f = 0.5f + 0.8f * value_noise((x + z) * 2.5f, (y - z) * 2.5f, sd) + 0.2f * leaves;
            break;
        }
        case TEX_BARK:
            f = 0.7f + 0.45f * value_noise((x + y) * 12.0f, z * 1.5f, sd);
            break;
        case TEX_BANDS:
            if (frac((z + 0.5f * (x + y)) * 2.5f) < 0.4f) { alb[0] = alb[1] = alb[2] = 0.92f; }
            f = 1.0f;
            break;
        default:
            return -1;
        }
        const float shade = ambient + 0.08f * normal[3 * i + 2] + diffuse * lam[i];
        for (int c = 0; c < 3; ++c) {
            float val = alb[c] * f;
            val *= shade;
            val = minf(val, 1.0f);
            val = maxf(val, 0.0f);
            val *= 255.0f;
            val += 0.5f;
            rgb[c * K + i] = (uint8_t)val;
        }
    }
    return 0;
}
/* ------------------------------------------------------------------------------------------- shadows */

/* Occlusion of rays in one direction s (the sun) by a triangle soup: triangles binned into a uniform 2-D grid
 * in the plane perpendicular to s (their projected bounding boxes), each cell's list sorted by the triangles'
 * largest height h = v.s, highest first; a ray from p only meets triangles reaching above h(p), so a cell's scan
 * stops at the first lower one. The ray/triangle test is Moeller-Trumbore in float64 (t > 0). */
typedef struct {
    double v0[3], a[3], b[3], c[3], det; /* u det = (p - v0).a, v det = (p - v0).b, t det = (p - v0).c, det > 0 */
} SunTri;

typedef struct {
    double s[3], e1[3], e2[3];  /* direction and the grid plane's axes */
    double x0, y0, inv_cell;    /* grid origin and 1 / cell size */
    int64_t nx, ny;
    int64_t *start;             /* [nx ny + 1] offsets into entries */
    int32_t *entries;           /* triangle indices, per cell highest first */
    SunTri *tab;
    double *hmax;
} SunGrid;


typedef struct { double h; int32_t k; } Ranked;

static int by_height_desc(const void *x, const void *y) { /* highest first, then by index */
    const Ranked *a = (const Ranked *)x, *b = (const Ranked *)y;
    if (a->h != b->h) return a->h < b->h ? 1 : -1;
    return (a->k > b->k) - (a->k < b->k);
}

void sun_grid_free(SunGrid *g) {
    if (!g) return;
    free(g->start); free(g->entries); free(g->tab); free(g->hmax); free(g);
}

#define GRID_MARGIN 1e-6 /* m added around projected boxes and below heights: the 3-D test decides */

SunGrid *sun_grid_new(const float *verts, const uint32_t *tris, int64_t T, const float *sun, double cells_per_tri) {
    SunGrid *g = (SunGrid *)calloc(1, sizeof(SunGrid));
    if (!g) return NULL;
    double n = sqrt((double)sun[0] * sun[0] + (double)sun[1] * sun[1] + (double)sun[2] * sun[2]);
    for (int j = 0; j < 3; ++j) g->s[j] = sun[j];
    double u[3] = {g->s[0] / n, g->s[1] / n, g->s[2] / n};
    double ref[3] = {0, 0, 0};
    ref[fabs(u[0]) < 0.6 ? 0 : (fabs(u[1]) < 0.6 ? 1 : 2)] = 1.0;
    cross3(u, ref, g->e1);
    double l1 = sqrt(dot3(g->e1, g->e1));
    for (int j = 0; j < 3; ++j) g->e1[j] /= l1;
    cross3(u, g->e1, g->e2);
    g->tab = (SunTri *)malloc(sizeof(SunTri) * (size_t)(T > 0 ? T : 1));
    g->hmax = (double *)malloc(sizeof(double) * (size_t)(T > 0 ? T : 1));
    double *box = (double *)malloc(sizeof(double) * 4 * (size_t)(T > 0 ? T : 1));
    Ranked *order = (Ranked *)malloc(sizeof(Ranked) * (size_t)(T > 0 ? T : 1));
    if (!g->tab || !g->hmax || !box || !order) { free(box); free(order); sun_grid_free(g); return NULL; }
    double xmin = INFINITY, xmax = -INFINITY, ymin = INFINITY, ymax = -INFINITY;
    int64_t used = 0;
    for (int64_t k = 0; k < T; ++k) {
        double v[3][3];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) v[i][j] = (double)verts[3 * (int64_t)tris[3 * k + i] + j];
        SunTri *t = g->tab + k;
        double e1[3], e2[3];
        for (int j = 0; j < 3; ++j) { e1[j] = v[1][j] - v[0][j]; e2[j] = v[2][j] - v[0][j]; t->v0[j] = v[0][j]; }
        cross3(g->s, e2, t->a);
        cross3(e1, g->s, t->b);
        cross3(e1, e2, t->c);
        t->det = dot3(e1, t->a);
        if (t->det < 0) {
            for (int j = 0; j < 3; ++j) { t->a[j] = -t->a[j]; t->b[j] = -t->b[j]; t->c[j] = -t->c[j]; }
            t->det = -t->det;
        }
        double *bx = box + 4 * k;
        bx[0] = bx[2] = INFINITY; bx[1] = bx[3] = -INFINITY;
        g->hmax[k] = -INFINITY;
        for (int i = 0; i < 3; ++i) {
            const double x = dot3(v[i], g->e1), y = dot3(v[i], g->e2), h = dot3(v[i], g->s);
            if (x < bx[0]) bx[0] = x;
            if (x > bx[1]) bx[1] = x;
            if (y < bx[2]) bx[2] = y;
            if (y > bx[3]) bx[3] = y;
            if (h > g->hmax[k]) g->hmax[k] = h;
        }
        if (!(t->det > 0)) continue; /* parallel to the rays: never hit */
        order[used].h = g->hmax[k];
        order[used++].k = (int32_t)k;
        if (bx[0] < xmin) xmin = bx[0];
        if (bx[1] > xmax) xmax = bx[1];
        if (bx[2] < ymin) ymin = bx[2];
        if (bx[3] > ymax) ymax = bx[3];
    }
    if (used == 0) { xmin = ymin = 0; xmax = ymax = 1; }
    xmin -= GRID_MARGIN; ymin -= GRID_MARGIN; xmax += GRID_MARGIN; ymax += GRID_MARGIN;
    double cell = sqrt((xmax - xmin) * (ymax - ymin) / (cells_per_tri * (double)(used > 0 ? used : 1)));
    if (!(cell > 0)) cell = 1.0;
    if ((xmax - xmin) / cell > 4096) cell = (xmax - xmin) / 4096;
    if ((ymax - ymin) / cell > 4096) cell = (ymax - ymin) / 4096;
    g->x0 = xmin; g->y0 = ymin; g->inv_cell = 1.0 / cell;
    g->nx = (int64_t)((xmax - xmin) * g->inv_cell) + 1;
    g->ny = (int64_t)((ymax - ymin) * g->inv_cell) + 1;
    const int64_t ncell = g->nx * g->ny;
    g->start = (int64_t *)calloc((size_t)ncell + 1, sizeof(int64_t));
    if (!g->start) { free(box); free(order); sun_grid_free(g); return NULL; }
    qsort(order, (size_t)used, sizeof(Ranked), by_height_desc);
    for (int pass = 0; pass < 2; ++pass) { /* count, then fill (in height order) */
        for (int64_t i = 0; i < used; ++i) {
            const int32_t k = order[i].k;
            const double *bx = box + 4 * k;
            const int64_t cx0 = (int64_t)((bx[0] - GRID_MARGIN - g->x0) * g->inv_cell);
            const int64_t cx1 = (int64_t)((bx[1] + GRID_MARGIN - g->x0) * g->inv_cell);
            const int64_t cy0 = (int64_t)((bx[2] - GRID_MARGIN - g->y0) * g->inv_cell);
            const int64_t cy1 = (int64_t)((bx[3] + GRID_MARGIN - g->y0) * g->inv_cell);
            for (int64_t cy = cy0 < 0 ? 0 : cy0; cy <= cy1 && cy < g->ny; ++cy)
                for (int64_t cx = cx0 < 0 ? 0 : cx0; cx <= cx1 && cx < g->nx; ++cx) {
                    const int64_t c = cy * g->nx + cx;
                    if (pass == 0) g->start[c + 1] += 1;
                    else g->entries[g->start[c]++] = k;
                }
        }
        if (pass == 0) {
            for (int64_t c = 0; c < ncell; ++c) g->start[c + 1] += g->start[c];
            g->entries = (int32_t *)malloc(sizeof(int32_t) * (size_t)(g->start[ncell] > 0 ? g->start[ncell] : 1));
            if (!g->entries) { free(box); free(order); sun_grid_free(g); return NULL; }
        }
    }
    for (int64_t c = ncell; c > 0; --c) g->start[c] = g->start[c - 1]; /* the fill moved each start to its end */
    g->start[0] = 0;
    free(box); free(order);
    return g;
}

/* occluded[i] = 1 where the ray from origin rays[i, :3] towards the grid's direction hits a triangle. */
void sun_grid_occluded(const SunGrid *g, const float *rays, int64_t L, uint8_t *occluded) {
    for (int64_t i = 0; i < L; ++i) {
        const double p[3] = {rays[6 * i], rays[6 * i + 1], rays[6 * i + 2]};
        occluded[i] = 0;
        const int64_t cx = (int64_t)floor((dot3(p, g->e1) - g->x0) * g->inv_cell);
        const int64_t cy = (int64_t)floor((dot3(p, g->e2) - g->y0) * g->inv_cell);
        if (cx < 0 || cy < 0 || cx >= g->nx || cy >= g->ny) continue;
        const int64_t c = cy * g->nx + cx;
        const double h = dot3(p, g->s) - GRID_MARGIN;
        for (int64_t e = g->start[c]; e < g->start[c + 1]; ++e) {
            const int32_t k = g->entries[e];
            if (g->hmax[k] < h) break;
            const SunTri *t = g->tab + k;
            const double d[3] = {p[0] - t->v0[0], p[1] - t->v0[1], p[2] - t->v0[2]};
            const double U = dot3(d, t->a);
            if (U < 0 || U > t->det) continue;
            const double V = dot3(d, t->b);
            if (V < 0 || U + V > t->det) continue;
            if (dot3(d, t->c) > 0) { occluded[i] = 1; break; }
        }
    }
}
"""
