"""Log rendered depth (and RGB) panels of a fixed validation frame and camera.

Each validation epoch (every ``every_n_epochs``, and the last) the pre-training model
renders one whole camera view of the first validation batch with that batch's validation
mask, and writes one PNG per row under ``<run>/renders/`` (and to TensorBoard as
``render/depth`` / ``render/rgb`` when a TensorBoardLogger is attached):

- ``depth_epochXXX_stepYYYYYY.png``: ground truth | rendered | |error|, metres, with a shared
  depth colour bar and the error's own bar; grey = no ground truth, light grey = ground truth
  beyond the volume's box (rendering stops at the box, so it is never a target).
- ``rgb_...png`` (runs that render colour): input with mask | rendered | target.

Pixels whose 3D point (ground-truth depth where known -- for sparse LiDAR ground truth the
points' depth interpolated within ``sparse_fill`` pixels -- else the rendered depth) falls in a masked input
region are outlined on every panel. Drawing lives in :mod:`unipad.plotting.render_panels`.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_only

from unipad.callbacks.pictures import log_image, picture_due
from unipad.geometry import inside_box
from unipad.masking.image_patches import upsample_mask
from unipad.plotting.image_file import write_image
from unipad.plotting.render_panels import depth_row, rgb_row, smooth_fill
from unipad.rays.full_image import full_image_rays
from unipad.tasks.seeding import step_generator
from unipad.types import RayBundle, SensorBatch

log = logging.getLogger(__name__)


class RenderMaps(L.Callback):
    """Render a whole view of the first validation batch every ``every_n_epochs`` epochs.

    Args:
        every_n_epochs: logging period in epochs (the last epoch is always rendered).
        frame: frame index inside the first validation batch.
        camera: camera index (0 = CAM_FRONT in the synthetic world).
        downsample: render every k-th pixel (the official code uses 2).
        chunk_rays: rays per chunk (bounded memory).
        max_depth: depth colour-scale maximum in metres (default: the 98th percentile of the GT
            inside the volume's box; GT beyond it is drawn light grey, as it is never a target).
        max_error: error colour-scale maximum in metres (default: max_depth / 4).
        panel_width: minimum width of each panel in pixels (nearest-neighbour upsampling by an
            integer factor).
        dot_size: diameter in output pixels of a sparse ground-truth point (projected LiDAR).
        sparse_fill: with sparse GT, a pixel without a point within this many rendered pixels of
            points takes their interpolated depth when deciding whether it is masked (else the
            rendered depth), so the outline follows the scene rather than single scan lines.
        dirname: PNG folder inside the run folder.
    """

    def __init__(
        self,
        every_n_epochs: int = 1,
        frame: int = 0,
        camera: int = 0,
        downsample: int = 1,
        chunk_rays: int = 8192,
        max_depth: float | None = None,
        max_error: float | None = None,
        panel_width: int = 352,
        dot_size: int = 5,
        sparse_fill: float = 4.0,
        dirname: str = "renders",
    ):
        for key, value in (("downsample", downsample), ("chunk_rays", chunk_rays), ("panel_width", panel_width),
                           ("dot_size", dot_size)):
            if int(value) < 1:
                raise ValueError(f"callbacks.render_maps.{key}={value}: expected a positive integer")
        for key, value, what in (("max_depth", max_depth, "metres or null"), ("max_error", max_error, "metres or null"),
                                 ("sparse_fill", sparse_fill, "pixels")):
            if value is not None and not float(value) > 0:
                raise ValueError(f"callbacks.render_maps.{key}={value}: expected a positive number of {what}")
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.frame, self.camera, self.downsample = int(frame), int(camera), int(downsample)
        self.chunk_rays = int(chunk_rays)
        self.max_depth, self.max_error = max_depth, max_error
        self.panel_width, self.dot_size = int(panel_width), int(dot_size)
        self.sparse_fill = float(sparse_fill)
        self.dirname = dirname
        self._batch: SensorBatch | None = None
        self.written: list[Path] = []
        self.seconds: list[float] = []  # wall time of each call (render + drawing + writing)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0 and dataloader_idx == 0:
            self._batch = batch

    @rank_zero_only
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._batch is None or self._batch.lidar2img is None or not picture_due(trainer, self.every_n_epochs):
            return
        start = time.perf_counter()
        caption = f"validation frame {self.frame}, camera {self.camera}, epoch {trainer.current_epoch}, step {trainer.global_step}"
        panels = self.render(pl_module, self._batch, caption)
        out_dir = Path(trainer.default_root_dir) / self.dirname
        out_dir.mkdir(parents=True, exist_ok=True)
        for name, img in panels.items():
            path = out_dir / f"{name}_epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}.png"
            write_image(path, img, [cv2.IMWRITE_PNG_COMPRESSION, 3])  # atomic; a full disk raises naming it
            self.written.append(path)
            log_image(trainer, f"render/{name}", img)
        self.seconds.append(time.perf_counter() - start)
        log.debug("render_maps: %s in %.2f s", ", ".join(panels), self.seconds[-1])
        self._batch = None

    @torch.no_grad()
    def render_arrays(self, pl_module: L.LightningModule, batch: SensorBatch) -> dict[str, np.ndarray]:
        """One whole view (``frame``, ``camera``, every ``downsample``-th pixel) rendered with the validation mask.

        Returns [h, w] arrays: ``depth`` (rendered, m), ``gt`` (m, 0 where none), ``has_gt``, ``in_volume`` (the
        ground-truth point lies in the volume's box), ``masked`` (the pixel's point is in a masked input region;
        absent without masks); with colour also [h, w, 3] ``rgb`` (rendered) and ``rgb_target`` in [0, 1], and
        ``camera_visible`` where the camera branch saw the pixel unmasked.
        """
        was_training = pl_module.training
        pl_module.eval()
        try:
            gen = step_generator(pl_module.seed, "val", 0, pl_module.global_rank, "mask")
            volume, outs = pl_module.encode(batch, gen)
            f = min(self.frame, volume.features.shape[0] - 1)
            frame_volume = type(volume)(volume.features[f : f + 1], volume.grid)
            rays, (h, w) = full_image_rays(batch, f, self.camera, self.downsample)
            need_rgb = pl_module.need_rgb and rays.rgb is not None
            out = pl_module.renderer.render_chunked(frame_volume, rays, chunk_rays=self.chunk_rays, need_rgb=need_rgb)
            pred = out.depth.float()
            sparse = batch.depth_maps is None  # then the depth targets are projected LiDAR points
            has_gt = rays.has_depth.view(h, w).cpu().numpy()
            gt = torch.where(rays.has_depth, rays.depth, torch.zeros_like(rays.depth)).view(h, w).cpu().numpy()
            surface, known = smooth_fill(gt, has_gt, self.sparse_fill) if sparse else (gt, has_gt)
            probe = torch.where(torch.from_numpy(known).to(pred.device).view(1, -1),
                                torch.from_numpy(surface).to(pred).view(1, -1), pred)
            masked = self.pixel_masked(pl_module, rays, probe, outs, f, volume.features.shape[0])
            # rendering stops at the box exit: ground truth beyond it is no target (the samplers drop it)
            in_volume = inside_box(volume.grid, rays.origins + rays.directions * rays.depth[..., None])
        finally:
            pl_module.train(was_training)
        arrays = {"depth": pred.view(h, w).cpu().numpy(), "gt": gt, "has_gt": has_gt,
                  "in_volume": in_volume.view(h, w).cpu().numpy(), "sparse_gt": np.asarray(sparse)}
        if masked is not None:
            arrays["masked"] = masked.view(h, w).cpu().numpy()
        if need_rgb and out.rgb is not None:
            arrays["rgb"] = out.rgb.view(h, w, 3).float().cpu().numpy()
            arrays["rgb_target"] = rays.rgb.view(h, w, 3).float().cpu().numpy()
            visible = self.camera_visible(outs, f, (h, w))
            if visible is not None:
                arrays["camera_visible"] = visible
        return arrays

    def panels(self, arrays: dict[str, np.ndarray], caption: str = "") -> dict[str, np.ndarray]:
        """The depth (and RGB) panel rows, RGB uint8, of :meth:`render_arrays`' output."""
        masked = arrays.get("masked")
        panels = {
            "depth": depth_row(
                arrays["gt"], arrays["has_gt"], arrays["depth"], masked, arrays["in_volume"],
                sparse=bool(arrays["sparse_gt"]), min_width=self.panel_width, max_depth=self.max_depth,
                max_error=self.max_error, dot=self.dot_size, caption=f"depth: {caption}" if caption else "",
            )
        }
        if "rgb" in arrays:
            panels["rgb"] = rgb_row(
                arrays["rgb_target"], arrays["rgb"], arrays.get("camera_visible"), masked,
                min_width=self.panel_width, caption=f"colour: {caption}" if caption else "",
            )
        return panels

    def render(self, pl_module: L.LightningModule, batch: SensorBatch, caption: str = "") -> dict[str, np.ndarray]:
        """Depth (and RGB) panel rows, RGB uint8, for one view, using the validation mask of batch 0."""
        return self.panels(self.render_arrays(pl_module, batch), caption)

    @staticmethod
    def pixel_masked(pl_module, rays: RayBundle, depth: torch.Tensor, outs: list, frame: int, batch_size: int):
        """[1, R] bool: the point at ``depth`` [1, R] metres along each pixel ray is in a masked input region.

        The branch outputs cover the whole batch, so the frame's rays are repeated over it and row
        ``frame`` is read back; None when no branch masks its input.
        """
        rep = lambda t: t.expand(batch_size, *t.shape[1:])  # noqa: E731
        probe = dataclasses.replace(rays, origins=rep(rays.origins), directions=rep(rays.directions), depth=rep(depth),
                                    has_depth=rep(rays.has_depth), valid=rep(rays.valid), rgb=None)
        flags = pl_module.ray_masked(probe, outs)
        return None if flags is None else flags[frame : frame + 1]

    def camera_visible(self, outs: list, frame: int, hw: tuple[int, int]) -> np.ndarray | None:
        """[h, w] bool: the rendered view's pixels the image encoder saw (None without a camera mask)."""
        cam = next((o for o in outs if getattr(o, "visible", None) is not None), None)
        if cam is None:
            return None
        vis = cam.visible[frame, self.camera]  # [1, hp, wp] at the mask stride of the padded image
        stride = cam.image_hw[0] // vis.shape[-2]
        h, w = hw
        full = upsample_mask(vis[None], (h * self.downsample, w * self.downsample), stride)[0, 0]
        return full[:: self.downsample, :: self.downsample][:h, :w].cpu().numpy()
