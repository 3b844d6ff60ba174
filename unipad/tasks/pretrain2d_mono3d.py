"""The FCOS3D-style 2D stage (``experiment=pretrain2d_mono3d``): ``ImagePretrainTask`` with a pretext that reads
each image's 3D boxes and camera calibration (``unipad.data.synthetic.mono3d_pool``) and logs its loss terms.
The export is the same as every 2D stage's (``camera_encoder`` + ``pretext``), loaded by ``encoder.init=stage``.
"""
from __future__ import annotations

from typing import Any

import torch

from unipad.tasks.pretrain2d import ImagePretrainTask


class Mono3DImagePretrainTask(ImagePretrainTask):
    """Args: as ``ImagePretrainTask``; ``pretext`` is ``heads.mono3d_pretext.Mono3DPretext`` (no input mask)."""

    def shared_step(self, batch: dict[str, Any], stage: str, step: int) -> dict[str, torch.Tensor]:
        for key in ("boxes", "box_labels", "lidar2img", "cam2lidar"):
            if key not in batch:
                raise ValueError(f"task=pretrain2d pretext2d=mono3d: the batch has no '{key}'; expected "
                                 "data._target_=unipad.data.synthetic.mono3d_pool.Mono3DPoolDataModule")
        images = self.prepare(batch["image"])
        levels = self.backbone(images, None)
        out = self.pretext(levels, images, batch["boxes"], batch["box_labels"], batch["lidar2img"],
                           batch["cam2lidar"], image_hw=batch["image"].shape[-2:])
        n = len(batch["image"])
        for k, v in out.items():
            if k.startswith("loss_"):
                self.log(f"{stage}/{k}", v.detach(), batch_size=n, sync_dist=stage == "val")
        return out


__all__ = ["Mono3DImagePretrainTask"]
