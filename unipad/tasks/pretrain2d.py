"""2D pre-training of the camera backbone (the in-project stand-ins for ImageNet-initialised ConvNeXts).

One step: images of the synthetic image pool -> ImageNet normalisation, zero padding to a multiple of 32 ->
(a patch mask when the pretext has one) -> ConvNeXt levels (strides 4..32) -> pretext head -> loss. The export
(``pretrained.pt``) holds ``camera_encoder`` (the backbone, loaded by ``encoder.init=stage``) and ``pretext`` (the
head, for inspection only).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from unipad.encoders.camera_branch import prepare_images
from unipad.tasks.base import TaskBase
from unipad.tasks.seeding import step_generator


class ImagePretrainTask(TaskBase):
    """Args:
        backbone: the ConvNeXt (``encoder`` group) returning its 4 levels.
        pretext: ``heads.image_pretext.SparKPretext`` or ``SemanticPretext``; its ``mask`` (or None) masks the input.
        optimizer, scheduler, lr_mult, run_config: as every task (``TaskBase.set_optimisation``).
        seed: base seed of the mask stream.
        image_mean, image_std: per-channel normalisation of [0, 1] images (ImageNet, as the camera branch).
        pad_divisor: images are zero-padded at the bottom / right to a multiple of this.
    """

    def __init__(
        self,
        backbone: nn.Module,
        pretext: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        seed: int = 0,
        lr_mult: dict[str, float] | None = None,
        image_mean: list[float] = (0.485, 0.456, 0.406),
        image_std: list[float] = (0.229, 0.224, 0.225),
        pad_divisor: int = 32,
        run_config: dict | None = None,
    ):
        super().__init__()
        self.backbone, self.pretext = backbone, pretext
        self.seed, self.pad_divisor = int(seed), int(pad_divisor)
        self.register_buffer("mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)
        self.set_optimisation(optimizer, scheduler, lr_mult, run_config)
        self._val: dict[str, torch.Tensor] = {}

    def export_modules(self) -> dict[str, nn.Module]:
        return {"camera_encoder": self.backbone, "pretext": self.pretext}

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] in [0, 1] -> normalised, zero-padded to multiples of ``pad_divisor``."""
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected [B, 3, H, W], got {list(images.shape)}")
        return prepare_images(images, self.mean, self.std, self.pad_divisor)

    def shared_step(self, batch: dict[str, Any], stage: str, step: int) -> dict[str, torch.Tensor]:
        images = self.prepare(batch["image"])
        visible = None
        mask = getattr(self.pretext, "mask", None)
        if mask is not None:
            gen = step_generator(self.seed, stage, step, self.global_rank, "mask")
            visible = mask(images.shape[0], images.shape[-2:], gen, device=images.device)
        levels = self.backbone(images, visible)
        return self.pretext(levels, images, visible, batch.get("semantic"))

    def training_step(self, batch: dict[str, Any], batch_idx: int):
        out = self.shared_step(batch, "train", self.global_step)
        self.last_loss_terms = {"total": out["loss"].detach()}  # read by callbacks.nonfinite_guard
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=len(batch["image"]), sync_dist=True)
        return out["loss"]

    def on_validation_epoch_start(self):
        self._val = {}

    def validation_step(self, batch: dict[str, Any], batch_idx: int):
        out = self.shared_step(batch, "val", batch_idx)
        n = len(batch["image"])
        sums = {"loss": out["loss"].detach().double() * n, "n": torch.tensor(float(n), dtype=torch.float64)}
        if "confusion" in out:
            sums["confusion"] = out["confusion"].double()
        for k, v in sums.items():
            self._val[k] = self._val[k] + v if k in self._val else v

    def on_validation_epoch_end(self):
        if not self._val:
            return
        conf = self._val.pop("confusion", None)
        tot = self.reduce_sums(self._val)
        self.log("val/loss", (tot["loss"] / tot["n"]).float(), sync_dist=False)
        if conf is not None:
            if self.trainer.world_size > 1:
                conf = self.all_gather(conf).sum(0)
            tp = conf.diag()
            union = conf.sum(0) + conf.sum(1) - tp
            present = conf.sum(1) > 0  # classes in the ground truth of the validation images
            self.log("val/pixel_acc", (tp.sum() / conf.sum().clamp_min(1)).float())
            self.log("val/miou", (tp[present] / union[present]).mean().float())
        self._val = {}


__all__ = ["ImagePretrainTask"]
