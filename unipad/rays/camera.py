"""Camera-ray strategies: depth-aware rays through projected LiDAR points, random pixels, dilation.

Each returns a bundle of [B, N * K] rays (N views, K rays per view, view-major) from the
camera centres, in the LiDAR frame.
"""
from __future__ import annotations

import torch

from unipad.geometry import VolumeGrid, in_image, inside_box, project_points
from unipad.rays.bundle import check_positive, choose, padded_bundle
from unipad.rays.pixels import camera_frames, gather_pixels, pixel_rays, rays_at_pixels
from unipad.types import RayBundle, SensorBatch


class DilationRays:
    """Every ``interval``-th pixel of every view (rows and columns), the paper's dilation sampling.

    ``grid``: depth targets outside its box are not supervised (None: no check).
    """

    def __init__(self, interval: int = 16, grid: VolumeGrid | None = None):
        self.interval = check_positive("interval", interval)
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
        return rays_at_pixels(batch, rows, cols, torch.ones_like(rows, dtype=torch.bool), self.grid)


class RandomRays:
    """``rays_per_view`` pixels drawn uniformly without replacement from each view.

    ``grid``: depth targets outside its box are not supervised (None: no check).
    """

    def __init__(self, rays_per_view: int = 512, grid: VolumeGrid | None = None):
        self.rays_per_view = check_positive("rays_per_view", rays_per_view)
        self.grid = grid

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        B, N = batch.lidar2img.shape[:2]
        H, W = batch.image_hw
        K = min(self.rays_per_view, H * W)
        keys = torch.rand(B * N, H * W, generator=generator).to(batch.lidar2img.device)
        lin = keys.topk(K, dim=1).indices.view(B, N, K)
        return rays_at_pixels(batch, lin // W, lin % W, torch.ones_like(lin, dtype=torch.bool), self.grid)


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
        self.rays_per_view = check_positive("rays_per_view", rays_per_view)
        self.grid = grid
        if max_depth <= 0:
            raise ValueError(f"rays.max_depth={max_depth}: expected a positive depth threshold in metres")
        self.close_radius, self.far_radius, self.max_depth = float(close_radius), float(far_radius), float(max_depth)
        self.fill_pixels = bool(fill_pixels)

    def __call__(self, batch: SensorBatch, generator: torch.Generator) -> RayBundle:
        if self.fill_pixels and batch.images is None:  # colour-only rays without colour would supervise nothing
            raise ValueError("rays.fill_pixels=true (rays=depth_aware_rgb) tops views up with colour-only rays, but "
                             "the batch has no images: expected data.load_images=true, or rays=depth_aware")
        centres, _ = camera_frames(batch)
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
            ok = near_ok[None] & in_image(uv, z, (H, W)) & (z <= self.max_depth)
            for n in range(N):
                i, v = choose(ok[n], K, generator)
                vec = pts[i] - centres[b, n]
                dist = vec.norm(dim=-1)
                dirs[b, n], depth[b, n], valid[b, n] = vec / dist.clamp_min(1e-6)[:, None], dist, v
                rows[b, n] = uv[n, i, 1].floor().long().clamp(0, H - 1)
                cols[b, n] = uv[n, i, 0].floor().long().clamp(0, W - 1)
        has_depth = valid.clone()
        if self.fill_pixels:
            rows, cols, origins, dirs, valid = self._fill(batch, rows, cols, origins, dirs, valid, generator)
        rgb = None if batch.images is None else gather_pixels(batch.images, rows, cols)
        flat = lambda t: t.reshape(B, N * K, *t.shape[3:])  # noqa: E731
        return padded_bundle(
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
