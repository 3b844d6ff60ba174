"""The camera modality branch: masked images -> ConvNeXt -> FPN -> view transform -> volume.

Masking is SparK-style: a patch mask is drawn at the deepest stride, masked pixels are
zeroed and every conv/norm of the backbone keeps masked positions at zero. The view
transform then lifts the FPN features of all N views into the unified volume.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from unipad.geometry import VolumeGrid, in_image, project_points
from unipad.masking.image_patches import ImagePatchMask
from unipad.types import BranchOutput, SensorBatch, VoxelVolume


@dataclass
class CameraBranchOutput(BranchOutput):
    """Camera volume plus the patch mask it used.

    Attributes:
        visible: [B, N, 1, h, w] bool patch visibility at the mask stride, or None when unmasked.
        lidar2img: [B, N, 4, 4] of the batch (to label ray targets).
        image_hw: (H, W) of the padded images the view transform saw.
        depth_logits: [B, N, D, h, w] of depth-predicting view transforms, or None.
        depth_bins: [D] metres of those logits, or None.
    """

    visible: torch.Tensor | None = None
    lidar2img: torch.Tensor | None = None
    image_hw: tuple[int, int] | None = None
    depth_logits: torch.Tensor | None = None
    depth_bins: torch.Tensor | None = None

    def points_masked(self, xyz: torch.Tensor) -> torch.Tensor | None:
        """[B, R] bool: the point projects into a masked patch of at least one camera that sees it."""
        if self.visible is None:
            return None
        B, N = self.lidar2img.shape[:2]
        H, W = self.image_hw
        h, w = self.visible.shape[-2:]
        uv, z = project_points(xyz[:, None].expand(B, N, *xyz.shape[1:]), self.lidar2img)
        inside = in_image(uv, z, (H, W))
        col = (uv[..., 0] * w / W).floor().long().clamp(0, w - 1)
        row = (uv[..., 1] * h / H).floor().long().clamp(0, h - 1)
        vis = self.visible[:, :, 0].flatten(2)  # [B, N, h*w]
        patch_visible = vis.gather(2, row * w + col)
        return (inside & ~patch_visible).any(1)


def prepare_images(images: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, divisor: int) -> torch.Tensor:
    """[BN, 3, H, W] in [0, 1] -> ``(images - mean) / std`` zero-padded at the bottom / right to multiples of
    ``divisor`` (a backbone's deepest stride): [BN, 3, Hp, Wp]."""
    H, W = images.shape[-2:]
    pad_h, pad_w = -(-H // divisor) * divisor - H, -(-W // divisor) * divisor - W
    return nn.functional.pad((images - mean) / std, (0, pad_w, 0, pad_h))


class CameraBranch(nn.Module):
    """Multi-view images to a dense volume on the unified grid.

    Args:
        grid: the unified output grid.
        backbone: image backbone, forward(images [BN, 3, H, W], visible [BN, 1, h, w] | None) -> list of levels.
        fpn: neck on the backbone levels -> list of [BN, C, h_l, w_l].
        view_transform: forward(levels as [B, N, C, h_l, w_l], lidar2img, image_hw) -> output with .volume [B, C, Z, Y, X].
        mask: image patch mask, or None (fine-tuning).
        image_mean, image_std: per-channel normalisation applied to [0, 1] images (ImageNet by default).
        pad_divisor: images are zero-padded at the bottom/right to a multiple of this (the backbone's
            deepest stride), which keeps lidar2img valid; the view transform sees the padded size.
        grid_mask: image augmentation applied in training to the normalised, padded images [B*N, 3, Hp, Wp]
            before the backbone, called as ``grid_mask(images, generator)`` (``unipad.encoders.grid_mask.GridMask``:
            the official camera fine-tunes; the identity in eval mode), or None (default).
    """

    def __init__(
        self,
        grid: VolumeGrid,
        backbone: nn.Module,
        fpn: nn.Module,
        view_transform: nn.Module,
        mask: ImagePatchMask | None = None,
        image_mean: list[float] = (0.485, 0.456, 0.406),
        image_std: list[float] = (0.229, 0.224, 0.225),
        pad_divisor: int = 32,
        grid_mask: nn.Module | None = None,
    ):
        super().__init__()
        self.grid = grid
        self.backbone, self.fpn, self.view_transform = backbone, fpn, view_transform
        self.mask = mask
        self.grid_mask = grid_mask
        self.pad_divisor = int(pad_divisor)
        self.register_buffer("mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)

    def export_parts(self) -> dict[str, nn.Module]:
        """Separately loadable parts for fine-tuning (the paper's Table 16 ablates them)."""
        return {"camera_encoder": self.backbone, "fpn": self.fpn, "view_transform": self.view_transform}

    def image_levels(
        self, batch: SensorBatch, generator: torch.Generator | None = None
    ) -> tuple[list[torch.Tensor], torch.Tensor | None, tuple[int, int]]:
        """Masked images -> backbone -> FPN, without the lift.

        Returns:
            the FPN levels, each [B, N, C, h_l, w_l] (fine to coarse); the patch visibility [B*N, 1, h, w] bool
            (None when unmasked); (H, W) of the padded images.
        """
        if batch.images is None or batch.lidar2img is None:
            raise ValueError("the camera branch (modality=camera or fusion) needs images and lidar2img in the batch: "
                             f"expected data.load_images=true and data with cameras (got images="
                             f"{'None' if batch.images is None else 'loaded'}, lidar2img="
                             f"{'None' if batch.lidar2img is None else 'set'})")
        B, N = batch.images.shape[:2]
        images = prepare_images(batch.images.flatten(0, 1), self.mean, self.std, self.pad_divisor)
        Hp, Wp = images.shape[-2:]
        visible = None
        if self.mask is not None:
            if generator is None:
                raise ValueError("CameraBranch: a torch.Generator is required when masking is enabled")
            visible = self.mask(B * N, (Hp, Wp), generator, device=images.device)
        if self.grid_mask is not None and self.training:
            # after the patch mask's draw, so switching it on leaves a run's patch masks unchanged; on the
            # normalised, padded images as the official detectors (UVTR's extract_img_feat)
            images = self.grid_mask(images, generator)
        levels = self.fpn(self.backbone(images, visible))
        return [lv.view(B, N, *lv.shape[1:]) for lv in levels], visible, (Hp, Wp)

    def forward(self, batch: SensorBatch, generator: torch.Generator | None = None) -> CameraBranchOutput:
        levels, visible, (Hp, Wp) = self.image_levels(batch, generator)
        B, N = batch.images.shape[:2]
        out = self.view_transform(levels, batch.lidar2img, (Hp, Wp))
        return CameraBranchOutput(
            volume=VoxelVolume(out.volume, self.grid),
            masked=None,
            visible=None if visible is None else visible.view(B, N, *visible.shape[1:]),
            lidar2img=batch.lidar2img,
            image_hw=(Hp, Wp),
            depth_logits=out.depth_logits,
            depth_bins=out.depth_bins,
        )
