"""Geometry in one place: the voxel grid, voxelisation, ray/box clipping, projection, LiDAR depth images.

Axis order: volumes are indexed [Z, Y, X] (height first, as ``conv3d`` expects
[B, C, D=Z, H=Y, W=X]); integer voxel coordinates are stored as (b, z, y, x).
Metric points are (x, y, z) in the LiDAR frame, metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch


@dataclass(frozen=True)
class VolumeGrid:
    """Axis-aligned voxel grid over ``pc_range`` with cells of ``voxel_size``.

    Args:
        pc_range: (x0, y0, z0, x1, y1, z1) in metres, LiDAR frame.
        voxel_size: (dx, dy, dz) in metres; must divide the range exactly.
    """

    pc_range: tuple[float, float, float, float, float, float]
    voxel_size: tuple[float, float, float]

    def __init__(self, pc_range: Sequence[float], voxel_size: Sequence[float]):
        pc_range = tuple(float(v) for v in pc_range)
        voxel_size = tuple(float(v) for v in voxel_size)
        if len(pc_range) != 6:
            raise ValueError(f"pc_range: expected 6 numbers (x0, y0, z0, x1, y1, z1), got {list(pc_range)}")
        if len(voxel_size) != 3:
            raise ValueError(f"voxel_size: expected 3 numbers (dx, dy, dz), got {list(voxel_size)}")
        for axis, lo, hi, size in zip("xyz", pc_range[:3], pc_range[3:], voxel_size):
            if size <= 0:
                raise ValueError(f"voxel_size.{axis}={size}: expected a positive size in metres")
            if hi <= lo:
                raise ValueError(f"pc_range.{axis}: expected {axis}0 < {axis}1, got {lo} >= {hi}")
            n = (hi - lo) / size
            if abs(n - round(n)) > 1e-4:
                raise ValueError(
                    f"voxel_size.{axis}={size} does not divide pc_range {axis} extent {hi - lo:g} m "
                    f"({n:.4f} cells); expected an integer number of voxels"
                )
        object.__setattr__(self, "pc_range", pc_range)
        object.__setattr__(self, "voxel_size", voxel_size)

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        return tuple(int(round((hi - lo) / s)) for lo, hi, s in zip(self.pc_range[:3], self.pc_range[3:], self.voxel_size))

    @property
    def shape_zyx(self) -> tuple[int, int, int]:
        x, y, z = self.shape_xyz
        return (z, y, x)

    @property
    def lower(self) -> torch.Tensor:
        return torch.tensor(self.pc_range[:3])

    @property
    def upper(self) -> torch.Tensor:
        return torch.tensor(self.pc_range[3:])

    @property
    def scene_scale(self) -> float:
        """Isotropic factor mapping metres to the normalised frame: 1 / max |pc_range|."""
        return 1.0 / max(abs(v) for v in self.pc_range)

    def scaled(self, factor: Sequence[int]) -> "VolumeGrid":
        """Same range, voxels divided by integer ``factor`` (fx, fy, fz): the finer input grid."""
        return VolumeGrid(self.pc_range, [s / f for s, f in zip(self.voxel_size, factor)])

    def coarsened(self, factor: Sequence[int]) -> "VolumeGrid":
        """Same range, voxels multiplied by integer ``factor`` (fx, fy, fz)."""
        return VolumeGrid(self.pc_range, [s * f for s, f in zip(self.voxel_size, factor)])

    def to_index(self, xyz: torch.Tensor) -> torch.Tensor:
        """Metric points [..., 3] -> continuous voxel index (ix, iy, iz) [..., 3].

        Voxel centres sit at integer indices: index = (x - x0) / dx - 0.5.
        """
        lower = xyz.new_tensor(self.pc_range[:3])
        size = xyz.new_tensor(self.voxel_size)
        return (xyz - lower) / size - 0.5

    def voxel_coords(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Integer voxel (z, y, x) [..., 3] of metric points and a [...] bool inside-range mask."""
        idx = torch.floor((xyz - xyz.new_tensor(self.pc_range[:3])) / xyz.new_tensor(self.voxel_size)).long()
        x, y, z = self.shape_xyz
        inside = (idx >= 0).all(-1) & (idx[..., 0] < x) & (idx[..., 1] < y) & (idx[..., 2] < z)
        return idx.flip(-1), inside

    def voxel_centres(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """Metric centres of all voxels, [Z, Y, X, 3] (x, y, z)."""
        axes = [
            lo + (torch.arange(n, dtype=dtype, device=device) + 0.5) * s
            for lo, n, s in zip(self.pc_range[:3], self.shape_xyz, self.voxel_size)
        ]
        zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return torch.stack([xx, yy, zz], dim=-1)

    def ray_clip(self, origins: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Entry and exit distances of rays [..., 3] through the grid box (slab method).

        Returns (t_near, t_far), each [...]; t_near is clamped at 0 (origins inside
        the box) and t_far < t_near marks rays that miss the box.
        """
        lower = origins.new_tensor(self.pc_range[:3])
        upper = origins.new_tensor(self.pc_range[3:])
        safe = torch.where(directions.abs() < 1e-12, torch.full_like(directions, 1e-12), directions)
        inv = 1.0 / safe
        t0 = (lower - origins) * inv
        t1 = (upper - origins) * inv
        t_near = torch.minimum(t0, t1).amax(-1).clamp_min(0.0)
        t_far = torch.maximum(t0, t1).amin(-1)
        return t_near, t_far


@dataclass
class Voxels:
    """Sparse voxels of a batch: features [V, F] and coords [V, 4] long (b, z, y, x)."""

    features: torch.Tensor
    coords: torch.Tensor
    spatial_shape: tuple[int, int, int]
    batch_size: int


def voxelize(
    points: torch.Tensor,
    points_batch: torch.Tensor,
    grid: VolumeGrid,
    batch_size: int,
    max_points: int | None = None,
    max_voxels: int | None = None,
) -> Voxels:
    """Average packed points [P, 3+F] into the voxels of ``grid`` (points outside are dropped).

    Returns one voxel per occupied cell with the mean of its points' features (all 3+F
    columns, like HardSimpleVFE), coords sorted by (b, z, y, x).

    Caps (None = none), as the official hard voxelisation (mmcv ``Voxelization``, applied per frame):
    ``max_points`` keeps the first points of each voxel in input order; ``max_voxels`` keeps, per frame,
    the voxels whose first point comes earliest (the others are dropped with their points). The official
    pipeline shuffles the points first (``PointShuffle``), so "first" is a random subset there.
    """
    for key, cap in (("max_points", max_points), ("max_voxels", max_voxels)):
        if cap is not None and int(cap) < 1:
            raise ValueError(f"voxelize: {key}={cap}: expected a cap >= 1 (or None)")
    zyx, inside = grid.voxel_coords(points[:, :3])
    points, zyx, b = points[inside], zyx[inside], points_batch[inside]
    Z, Y, X = grid.shape_zyx
    key = ((b * Z + zyx[:, 0]) * Y + zyx[:, 1]) * X + zyx[:, 2]
    uniq, inverse = torch.unique(key, sorted=True, return_inverse=True)
    if max_points is not None or max_voxels is not None:
        keep = _capped_points(inverse, uniq // (X * Y * Z), max_points, max_voxels)
        points, key = points[keep], key[keep]
        uniq, inverse = torch.unique(key, sorted=True, return_inverse=True)
    sums = points.new_zeros(len(uniq), points.shape[1]).index_add_(0, inverse, points)
    counts = points.new_zeros(len(uniq)).index_add_(0, inverse, torch.ones_like(key, dtype=points.dtype))
    x = uniq % X
    y = (uniq // X) % Y
    z = (uniq // (X * Y)) % Z
    bb = uniq // (X * Y * Z)
    coords = torch.stack([bb, z, y, x], dim=1)
    return Voxels(sums / counts[:, None], coords, (Z, Y, X), batch_size)


def _rank_in_groups(group: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """[N] rank of each element within its group (``group`` [N] long), counted along ``order`` (a permutation)."""
    g = group[order]
    counts = torch.bincount(g)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(order)
    rank[order] = torch.arange(len(order), device=order.device) - starts[g]
    return rank


def _capped_points(
    inverse: torch.Tensor, voxel_frame: torch.Tensor, max_points: int | None, max_voxels: int | None
) -> torch.Tensor:
    """[P] bool: the points kept by the caps (``inverse`` [P]: voxel of each point, in input order;
    ``voxel_frame`` [V]: frame of each voxel)."""
    keep = torch.ones_like(inverse, dtype=torch.bool)
    n = torch.arange(len(inverse), device=inverse.device)
    if max_points is not None:  # the first max_points points of each voxel (a stable sort keeps input order)
        keep &= _rank_in_groups(inverse, torch.sort(inverse, stable=True).indices) < int(max_points)
    if max_voxels is not None:  # per frame, the voxels in order of their first point
        first = torch.full_like(voxel_frame, len(inverse)).scatter_reduce(0, inverse, n, reduce="amin")
        order = torch.sort(voxel_frame * (len(inverse) + 1) + first).indices
        keep &= (_rank_in_groups(voxel_frame, order) < int(max_voxels))[inverse]
    return keep


def points_in_voxel_mask(
    points: torch.Tensor, points_batch: torch.Tensor, mask: torch.Tensor, grid: VolumeGrid
) -> torch.Tensor:
    """Look up a per-voxel bool mask at metric points (e.g. which points fall in masked blocks).

    Args:
        points: [P, >=3] (x, y, z, ...) LiDAR frame, metres.
        points_batch: [P] long frame index.
        mask: [B, Z, Y, X] bool on ``grid`` (``grid.shape_zyx`` must equal (Z, Y, X)).
        grid: the grid the mask lives on (e.g. the input grid coarsened by the mask's block size).

    Returns:
        [P] bool, the mask at each point's voxel (False outside the grid).
    """
    if tuple(mask.shape[1:]) != grid.shape_zyx:
        raise ValueError(f"grid: shape (Z, Y, X) = {grid.shape_zyx} does not match the mask {tuple(mask.shape[1:])}")
    zyx, inside = grid.voxel_coords(points[:, :3])
    zyx = zyx.clamp_min(0)
    Z, Y, X = grid.shape_zyx
    zyx = torch.minimum(zyx, torch.tensor([Z - 1, Y - 1, X - 1], device=zyx.device))
    hit = mask[points_batch.long(), zyx[:, 0], zyx[:, 1], zyx[:, 2]]
    return hit & inside


def project_points(points: torch.Tensor, lidar2img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project LiDAR-frame points [..., M, 3] with lidar2img [..., 4, 4].

    Returns (uv [..., M, 2] pixel coordinates with (0, 0) the top-left pixel's corner
    so pixel (r, c) covers [c, c+1) x [r, r+1), and z [..., M] camera depth in metres).
    Computed in ``lidar2img``'s dtype with autocast off: under bf16 far points move by pixels.
    """
    points = points.to(lidar2img.dtype)
    homo = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
    with torch.autocast(lidar2img.device.type, enabled=False):
        cam = homo @ lidar2img.transpose(-1, -2)
    z = cam[..., 2]
    uv = cam[..., :2] / z.clamp_min(1e-6)[..., None]
    return uv, z


def in_image(uv: torch.Tensor, z: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """[..., M] bool: the projection (``project_points``' uv [..., M, 2], z [..., M]) is in front of the camera and
    inside its H x W image."""
    H, W = image_hw
    return (z > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)


def make_lidar2img(intrinsics: torch.Tensor, cam2lidar: torch.Tensor) -> torch.Tensor:
    """lidar2img [..., 4, 4] from pinhole intrinsics [..., 3, 3] and cam2lidar [..., 4, 4]."""
    k = torch.eye(4, dtype=intrinsics.dtype, device=intrinsics.device).expand(*intrinsics.shape[:-2], 4, 4).clone()
    k[..., :3, :3] = intrinsics
    return k @ torch.linalg.inv(cam2lidar)


def inside_box(grid: VolumeGrid | None, xyz: torch.Tensor) -> torch.Tensor:
    """[...] bool: metric points xyz [..., 3] strictly inside the grid's box (all True when grid is None)."""
    if grid is None:
        return torch.ones(xyz.shape[:-1], dtype=torch.bool, device=xyz.device)
    lo, hi = xyz.new_tensor(grid.pc_range[:3]), xyz.new_tensor(grid.pc_range[3:])
    return ((xyz > lo) & (xyz < hi)).all(-1)


def lidar_depth_image(
    points: torch.Tensor, points_batch: torch.Tensor, lidar2img: torch.Tensor, image_hw: Sequence[int]
) -> torch.Tensor:
    """Sparse camera z-depth [B, N, H, W] of LiDAR points projected into every view (nearest point wins, 0 = none).

    Args:
        points: packed LiDAR points [P, 3+F] (x, y, z first), LiDAR frame.
        points_batch: frame index [P] long of each point.
        lidar2img: [B, N, 4, 4] projection of each frame's N views.
        image_hw: (H, W) of the views in pixels.
    """
    B, N = lidar2img.shape[:2]
    H, W = image_hw
    out = points.new_full((B * N * H * W,), float("inf"))
    for b in range(B):
        pts = points[points_batch == b, :3]
        uv, z = project_points(pts[None].expand(N, -1, -1), lidar2img[b])
        col, row = uv[..., 0].floor().long(), uv[..., 1].floor().long()
        ok = (z > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        cam = torch.arange(N, device=pts.device)[:, None].expand_as(z)
        lin = ((b * N + cam) * H + row) * W + col
        out.scatter_reduce_(0, lin[ok], z[ok], reduce="amin")
    out[torch.isinf(out)] = 0.0
    return out.view(B, N, H, W)
