"""Log rendered depth (and RGB) maps of a fixed validation frame and camera.

Panels are ground truth | rendered | absolute error, written as PNG under
``<run>/renders/`` and to TensorBoard when a TensorBoardLogger is attached.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import lightning as L
import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.utilities import rank_zero_only

from unipad.samplers.rays import full_image_rays
from unipad.tasks.seeding import step_generator
from unipad.types import SensorBatch


def colorize(values: np.ndarray, vmax: float, valid: np.ndarray | None = None) -> np.ndarray:
    """[H, W] float -> [H, W, 3] uint8 RGB (turbo colormap over [0, vmax]; invalid pixels black)."""
    scaled = np.clip(values / max(vmax, 1e-6), 0.0, 1.0)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[..., ::-1].copy()
    if valid is not None:
        rgb[~valid] = 0
    return rgb


def depth_panel(gt: np.ndarray, pred: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """GT depth | rendered depth | |error| side by side, [H, 3W + 2*gap, 3] uint8 (pixels without GT are black)."""
    valid = gt > 0
    vmax = float(max_depth or (np.percentile(gt[valid], 98) if valid.any() else pred.max()))
    err = np.abs(pred - gt)
    gap = np.full((gt.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate(
        [colorize(gt, vmax, valid), gap, colorize(pred, vmax), gap, colorize(err, 0.25 * vmax, valid)], axis=1
    )


def rgb_panel(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """GT | rendered | |error| for [H, W, 3] float images in [0, 1]."""
    to8 = lambda a: (np.clip(a, 0, 1) * 255).astype(np.uint8)  # noqa: E731
    gap = np.full((gt.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([to8(gt), gap, to8(pred), gap, to8(np.abs(pred - gt) * 2)], axis=1)


class RenderMaps(L.Callback):
    """Render a whole view of the first validation batch every ``every_n_epochs`` epochs.

    Args:
        every_n_epochs: logging period in epochs.
        frame: frame index inside the first validation batch.
        camera: camera index (0 = CAM_FRONT in the synthetic world).
        downsample: render every k-th pixel (the official code uses 2).
        chunk_rays: rays per chunk (bounded memory).
        max_depth: colour-scale maximum in metres (default: 98th percentile of GT).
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
        dirname: str = "renders",
    ):
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.frame, self.camera, self.downsample = int(frame), int(camera), int(downsample)
        self.chunk_rays = int(chunk_rays)
        self.max_depth = max_depth
        self.dirname = dirname
        self._batch: SensorBatch | None = None
        self.written: list[Path] = []

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0 and dataloader_idx == 0:
            self._batch = batch

    @rank_zero_only
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or self._batch is None or self._batch.lidar2img is None:
            return
        last = trainer.max_epochs is not None and trainer.current_epoch >= trainer.max_epochs - 1
        if trainer.current_epoch % self.every_n_epochs and not last:
            return
        panels = self.render(pl_module, self._batch)
        out_dir = Path(trainer.default_root_dir) / self.dirname
        out_dir.mkdir(parents=True, exist_ok=True)
        tb = next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)
        for name, img in panels.items():
            path = out_dir / f"{name}_epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}.png"
            cv2.imwrite(str(path), img[..., ::-1])
            self.written.append(path)
            if tb is not None:
                tb.experiment.add_image(f"render/{name}", img, trainer.global_step, dataformats="HWC")
        self._batch = None

    @torch.no_grad()
    def render(self, pl_module: L.LightningModule, batch: SensorBatch) -> dict[str, np.ndarray]:
        """Depth (and RGB) panels for one view, using the validation mask of batch 0."""
        was_training = pl_module.training
        pl_module.eval()
        try:
            gen = step_generator(pl_module.seed, "val", 0, pl_module.global_rank, "mask")
            volume, _ = pl_module.encode(batch, gen)
            f = min(self.frame, volume.features.shape[0] - 1)
            volume = type(volume)(volume.features[f : f + 1], volume.grid)
            rays, (h, w) = full_image_rays(batch, f, self.camera, self.downsample)
            need_rgb = pl_module.need_rgb and rays.rgb is not None
            out = pl_module.renderer.render_chunked(volume, rays, chunk_rays=self.chunk_rays, need_rgb=need_rgb)
        finally:
            pl_module.train(was_training)
        gt = torch.where(rays.has_depth, rays.depth, torch.zeros_like(rays.depth)).view(h, w).cpu().numpy()
        panels = {"depth": depth_panel(gt, out.depth.view(h, w).float().cpu().numpy(), self.max_depth)}
        if need_rgb and out.rgb is not None:
            panels["rgb"] = rgb_panel(rays.rgb.view(h, w, 3).cpu().numpy(), out.rgb.view(h, w, 3).float().cpu().numpy())
        return panels
