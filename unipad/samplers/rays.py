"""Ray selection: which rays of a frame are rendered and supervised (the ``sampler`` group).

Every sampler maps a ``SensorBatch`` to a ``RayBundle`` with a fixed number of rays per
frame (padding rays have ``valid=False``), so the render head sees dense [B, R] tensors.
Randomness comes only from the ``torch.Generator`` passed in, which makes training
reproducible and resumable (the task seeds it from the global step).

Paper / official-code facts behind the defaults: 512 rays per camera view; depth-aware
rays go from the camera centre through projected LiDAR points, dropping points closer
than 3 m (xy) to the sensor; dilation takes every I-th pixel; random takes K pixels.
LiDAR pre-training uses the same camera rays (depth loss only); rays from the LiDAR origin
are for data without cameras (:class:`CameraOrLidarRays` picks per batch).

Depth targets never lie outside the volume: with a ``grid`` every sampler drops (LiDAR
points) or un-supervises (pixel rays: ``has_depth`` False, colour kept) targets outside the
grid box, because rendering stops at the box exit and such a target is unreachable.
"""
from __future__ import annotations

import logging

import torch

from unipad.geometry import VolumeGrid, project_points
from unipad.types import RayBundle, SensorBatch


def _check_positive(name: str, value: int) -> int:
    if int(value) <= 0:
        raise ValueError(f"sampler.{name}={value}: expected a positive number of rays")
    return int(value)


def _choose(candidates: torch.Tensor, k: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick up to ``k`` entries of a [M] bool candidate mask without replacement.

    Returns (indices [k] long, valid [k] bool); missing picks are index 0, valid False.
    """
    idx = candidates.nonzero(as_tuple=True)[0]
    perm = torch.randperm(len(idx), generator=generator, device="cpu").to(idx.device)
    chosen = idx[perm[:k]]
    valid = torch.zeros(k, dtype=torch.bool, device=idx.device)
    valid[: len(chosen)] = True
    out = torch.zeros(k, dtype=torch.long, device=idx.device)
    out[: len(chosen)] = chosen
    return out, valid


def inside_box(grid: VolumeGrid | None, xyz: torch.Tensor) -> torch.Tensor:
    """[...] bool: metric points xyz [..., 3] strictly inside the grid's box (all True when grid is None)."""
    if grid is None:
        return torch.ones(xyz.shape[:-1], dtype=torch.bool, device=xyz.device)
    lo, hi = xyz.new_tensor(grid.pc_range[:3]), xyz.new_tensor(grid.pc_range[3:])
    return ((xyz > lo) & (xyz < hi)).all(-1)


def _bundle(origins, directions, depth, has_depth, valid, rgb=None) -> RayBundle:
    directions = torch.where(valid[..., None], directions, torch.tensor([1.0, 0.0, 0.0], device=directions.device))
    return RayBundle(origins, directions, depth, has_depth & valid, valid, rgb)


class LidarOriginRays:
    """Rays from the LiDAR origin (0, 0, 0) to ``rays_per_frame`` random LiDAR points.

    Depth target: the point's range. Points outside the grid box or closer than
    ``min_range`` are not used. No colour.
    """

    def __init__(self, grid: VolumeGrid, rays_per_frame: int = 3072, min_range: float = 1.0):
        self.grid = grid
        self.rays_per_frame = _check_positive("rays_per_frame", rays_per_frame)
        self.min_range = float(min_range)

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        pts = batch.points[:, :3]
        rng = pts.norm(dim=-1)
        usable = (rng > self.min_range) & inside_box(self.grid, pts)
        B, K = batch.batch_size, self.rays_per_frame
        idx, valid = [], []
        for b in range(B):  # B is small; the per-ray work is vectorised
            i, v = _choose(usable & (batch.points_batch == b), K, generator)
            idx.append(i)
            valid.append(v)
        idx, valid = torch.stack(idx), torch.stack(valid)
        target = pts[idx]
        depth = rng[idx]
        directions = target / depth.clamp_min(1e-6)[..., None]
        origins = torch.zeros_like(target)
        return _bundle(origins, directions, depth, valid.clone(), valid)


def _camera_frames(batch: SensorBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera centres [B, N, 3] and pixel->LiDAR-direction matrices [B, N, 3, 3].

    A pixel (u, v) maps to the unnormalised direction M @ (u, v, 1) in the LiDAR frame
    whose camera-z component is 1, so distance t = z_depth * |M @ (u, v, 1)|.
    """
    if batch.cam2lidar is None or batch.lidar2img is None:
        raise ValueError("sampler: this ray sampler needs camera calibration (batch.cam2lidar / batch.lidar2img)")
    k4 = batch.lidar2img @ batch.cam2lidar  # camera -> image, [B, N, 4, 4]
    k_inv = torch.linalg.inv(k4[..., :3, :3])
    return batch.cam2lidar[..., :3, 3], batch.cam2lidar[..., :3, :3] @ k_inv


def pixel_rays(batch: SensorBatch, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rays through pixel positions uv [B, N, M, 2] (u right, v down, pixel units).

    Returns origins [B, N, M, 3], unit directions [B, N, M, 3] and the factor [B, N, M]
    that turns camera z-depth into distance along the ray.
    """
    centres, pix2dir = _camera_frames(batch)
    homo = torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)
    d = homo @ pix2dir.transpose(-1, -2)
    norm = d.norm(dim=-1)
    return centres[:, :, None].expand_as(d), d / norm[..., None], norm


def _gather_pixels(maps: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """maps [B, N, C, H, W], rows/cols [B, N, M] long -> [B, N, M, C]."""
    B, N, C, H, W = maps.shape
    flat = maps.reshape(B, N, C, H * W)
    lin = (rows * W + cols)[:, :, None].expand(B, N, C, rows.shape[-1])
    return flat.gather(3, lin).permute(0, 1, 3, 2)


class _PixelRays:
    """Shared tail of the pixel samplers: rays through chosen pixel centres.

    ``grid``: depth targets outside its box are not supervised (None: no check).
    """

    grid: VolumeGrid | None = None

    def _rays_at(self, batch: SensorBatch, rows: torch.Tensor, cols: torch.Tensor, valid: torch.Tensor) -> RayBundle:
        B, N, M = rows.shape
        uv = torch.stack([cols, rows], dim=-1).to(torch.float32) + 0.5
        origins, dirs, z2t = pixel_rays(batch, uv)
        if batch.depth_maps is not None:
            z = _gather_pixels(batch.depth_maps[:, :, None], rows, cols)[..., 0]
        else:
            z = _gather_pixels(lidar_depth_image(batch)[:, :, None], rows, cols)[..., 0]
        has_depth = valid & (z > 0) & inside_box(self.grid, origins + dirs * (z * z2t)[..., None])
        rgb = None if batch.images is None else _gather_pixels(batch.images, rows, cols)
        flat = lambda t: t.reshape(B, N * M, *t.shape[3:])  # noqa: E731
        return _bundle(
            flat(origins), flat(dirs), flat(z * z2t), flat(has_depth), flat(valid), None if rgb is None else flat(rgb)
        )


def lidar_depth_image(batch: SensorBatch) -> torch.Tensor:
    """Sparse camera z-depth [B, N, H, W] from projected LiDAR points (nearest point wins, 0 = none)."""
    B, N = batch.lidar2img.shape[:2]
    H, W = batch.image_hw
    out = batch.points.new_full((B * N * H * W,), float("inf"))
    for b in range(B):
        pts = batch.points[batch.points_batch == b, :3]
        uv, z = project_points(pts[None].expand(N, -1, -1), batch.lidar2img[b])
        col, row = uv[..., 0].floor().long(), uv[..., 1].floor().long()
        ok = (z > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        cam = torch.arange(N, device=pts.device)[:, None].expand_as(z)
        lin = ((b * N + cam) * H + row) * W + col
        out.scatter_reduce_(0, lin[ok], z[ok], reduce="amin")
    out[torch.isinf(out)] = 0.0
    return out.view(B, N, H, W)


class DilationRays(_PixelRays):
    """Every ``interval``-th pixel of every view (rows and columns), the paper's dilation sampling."""

    def __init__(self, interval: int = 16, grid: VolumeGrid | None = None):
        self.interval = _check_positive("interval", interval)
        self.grid = grid

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        B, N = batch.lidar2img.shape[:2]
        H, W = batch.image_hw
        dev = batch.lidar2img.device
        # a random phase per step, so all pixels are covered over training
        off = torch.randint(0, self.interval, (2,), generator=generator).tolist()
        r = torch.arange(off[0] % H, H, self.interval, device=dev)
        c = torch.arange(off[1] % W, W, self.interval, device=dev)
        rows, cols = torch.meshgrid(r, c, indexing="ij")
        rows = rows.reshape(1, 1, -1).expand(B, N, -1)
        cols = cols.reshape(1, 1, -1).expand(B, N, -1)
        return self._rays_at(batch, rows, cols, torch.ones_like(rows, dtype=torch.bool))


class RandomRays(_PixelRays):
    """``rays_per_view`` pixels drawn uniformly without replacement from each view."""

    def __init__(self, rays_per_view: int = 512, grid: VolumeGrid | None = None):
        self.rays_per_view = _check_positive("rays_per_view", rays_per_view)
        self.grid = grid

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        B, N = batch.lidar2img.shape[:2]
        H, W = batch.image_hw
        K = min(self.rays_per_view, H * W)
        keys = torch.rand(B * N, H * W, generator=generator).to(batch.lidar2img.device)
        lin = keys.topk(K, dim=1).indices.view(B, N, K)
        return self._rays_at(batch, lin // W, lin % W, torch.ones_like(lin, dtype=torch.bool))


class DepthAwareRays:
    """Rays from each camera centre through LiDAR points projected into that view.

    Per view, ``rays_per_view`` points are drawn among those with xy distance in
    (``close_radius``, ``far_radius``), positive camera depth not above ``max_depth``
    (the paper's tau), inside the image and (with ``grid``) inside the volume's box. Depth
    target: camera-to-point distance; colour:
    the pixel the point falls in. Views with too few points are topped up with pixel
    rays (colour only, no depth) when ``fill_pixels`` is set, else padded as invalid.
    """

    def __init__(
        self,
        rays_per_view: int = 512,
        close_radius: float = 3.0,
        far_radius: float = 100.0,
        max_depth: float = 60.0,
        fill_pixels: bool = False,
        grid: VolumeGrid | None = None,
    ):
        self.rays_per_view = _check_positive("rays_per_view", rays_per_view)
        self.grid = grid
        if max_depth <= 0:
            raise ValueError(f"sampler.max_depth={max_depth}: expected a positive depth threshold in metres")
        self.close_radius, self.far_radius, self.max_depth = float(close_radius), float(far_radius), float(max_depth)
        self.fill_pixels = bool(fill_pixels)

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        centres, _ = _camera_frames(batch)
        B, N = batch.lidar2img.shape[:2]
        H, W = batch.image_hw
        K = self.rays_per_view
        dev = batch.points.device
        origins = centres[:, :, None].expand(B, N, K, 3).clone()
        dirs = torch.zeros(B, N, K, 3, device=dev)
        depth = torch.zeros(B, N, K, device=dev)
        valid = torch.zeros(B, N, K, dtype=torch.bool, device=dev)
        rows = torch.zeros(B, N, K, dtype=torch.long, device=dev)
        cols = torch.zeros_like(rows)
        for b in range(B):
            pts = batch.points[batch.points_batch == b, :3]
            xy = pts[:, :2].norm(dim=-1)
            near_ok = (xy > self.close_radius) & (xy < self.far_radius) & inside_box(self.grid, pts)
            uv, z = project_points(pts[None].expand(N, -1, -1), batch.lidar2img[b])
            ok = near_ok[None] & (z > 0) & (z <= self.max_depth)
            ok &= (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
            for n in range(N):
                i, v = _choose(ok[n], K, generator)
                vec = pts[i] - centres[b, n]
                dist = vec.norm(dim=-1)
                dirs[b, n], depth[b, n], valid[b, n] = vec / dist.clamp_min(1e-6)[:, None], dist, v
                rows[b, n] = uv[n, i, 1].floor().long().clamp(0, H - 1)
                cols[b, n] = uv[n, i, 0].floor().long().clamp(0, W - 1)
        has_depth = valid.clone()
        if self.fill_pixels:
            rows, cols, origins, dirs, valid = self._fill(batch, rows, cols, origins, dirs, valid, generator)
        rgb = None if batch.images is None else _gather_pixels(batch.images, rows, cols)
        flat = lambda t: t.reshape(B, N * K, *t.shape[3:])  # noqa: E731
        return _bundle(
            flat(origins), flat(dirs), flat(depth), flat(has_depth), flat(valid), None if rgb is None else flat(rgb)
        )

    def _fill(self, batch, rows, cols, origins, dirs, valid, generator, stride: int = 4, sky: float = 0.4):
        """Top up views with pixel rays on a stride grid below the top ``sky`` fraction of the image."""
        B, N, K = rows.shape
        H, W = batch.image_hw
        r = torch.arange(int(H * sky), H, stride, device=rows.device)
        c = torch.arange(0, W, stride, device=rows.device)
        grid_r, grid_c = (t.reshape(-1) for t in torch.meshgrid(r, c, indexing="ij"))
        pick = torch.randint(0, len(grid_r), (B, N, K), generator=generator).to(rows.device)
        fr, fc = grid_r[pick], grid_c[pick]
        fo, fd, _ = pixel_rays(batch, torch.stack([fc, fr], dim=-1).float() + 0.5)
        need = ~valid
        rows, cols = torch.where(need, fr, rows), torch.where(need, fc, cols)
        origins = torch.where(need[..., None], fo, origins)
        dirs = torch.where(need[..., None], fd, dirs)
        return rows, cols, origins, dirs, torch.ones_like(valid)


log = logging.getLogger("unipad")


class CameraOrLidarRays:
    """LiDAR pre-training rays: camera rays when the batch has camera calibrations, else LiDAR-origin rays.

    The paper (and the official LiDAR config) renders along camera rays through the projected
    LiDAR points, depth loss only; data without cameras falls back to rays from the LiDAR origin.
    The choice is made per batch and logged whenever it changes (once per run for one data set).

    Args:
        camera: the camera-ray sampler (e.g. :class:`DepthAwareRays` without colour fill).
        lidar: the LiDAR-origin sampler.
    """

    def __init__(self, camera, lidar: LidarOriginRays):
        self.camera, self.lidar = camera, lidar
        self.last_choice: str | None = None

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        has_cameras = batch.lidar2img is not None and batch.cam2lidar is not None and batch.image_hw is not None
        choice = "camera" if has_cameras else "lidar_origin"
        if choice != self.last_choice:
            if has_cameras:
                log.info("ray sampler: camera rays through projected LiDAR points (%s, %d cameras)",
                         type(self.camera).__name__, batch.lidar2img.shape[1])
            else:
                log.info("ray sampler: rays from the LiDAR origin (the data has no camera calibration)")
            self.last_choice = choice
        return (self.camera if has_cameras else self.lidar)(batch, generator)


def full_image_rays(
    batch: SensorBatch, frame: int, camera: int, downsample: int = 1, grid: VolumeGrid | None = None
) -> tuple[RayBundle, tuple[int, int]]:
    """All pixel rays of one view (every ``downsample``-th pixel) for visualisation.

    Returns a RayBundle with B = 1 and R = h * w in row-major order, and (h, w). With ``grid``,
    pixels whose depth target lies outside the volume's box have ``has_depth`` False.
    """
    H, W = batch.image_hw
    rows = torch.arange(0, H, downsample, device=batch.lidar2img.device)
    cols = torch.arange(0, W, downsample, device=batch.lidar2img.device)
    rr, cc = torch.meshgrid(rows, cols, indexing="ij")
    sub = SensorBatch(
        points=batch.points[batch.points_batch == frame],
        points_batch=torch.zeros(int((batch.points_batch == frame).sum()), dtype=torch.long, device=batch.points.device),
        images=None if batch.images is None else batch.images[frame : frame + 1, camera : camera + 1],
        lidar2img=batch.lidar2img[frame : frame + 1, camera : camera + 1],
        cam2lidar=batch.cam2lidar[frame : frame + 1, camera : camera + 1],
        depth_maps=None if batch.depth_maps is None else batch.depth_maps[frame : frame + 1, camera : camera + 1],
        image_size=batch.image_hw,
        meta=batch.meta[frame : frame + 1],
    )
    shape = (1, 1, -1)
    pixels = _PixelRays()
    pixels.grid = grid
    bundle = pixels._rays_at(sub, rr.reshape(shape), cc.reshape(shape), torch.ones_like(rr, dtype=torch.bool).reshape(shape))
    return bundle, (len(rows), len(cols))
