"""Patch-wise image mask (SparK / UniPAD MaskConvNeXt style).

The mask lives on the patch grid of the backbone's deepest stride (paper / official code:
``downsample_scale=32``, ``mask_ratio=0.3``): one cell per ``patch_size`` x ``patch_size``
pixels, ``ceil(H / patch) x ceil(W / patch)`` cells per view. Per view exactly
``round(ratio * n_patches)`` patches are masked (a uniformly random subset drawn from the
given generator). True = visible throughout.

Finer resolutions (feature maps at stride s, or pixels) see the mask by nearest
upsampling with an integer factor (patch / s cells per patch), cropped to the target size,
so a cell at row y of a stride-s map belongs to patch ``floor(y * s / patch)`` even when the
image size is not a multiple of the patch size.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch


def upsample_mask(mask: torch.Tensor, size: Sequence[int], factor: int | Sequence[int] | None = None) -> torch.Tensor:
    """Nearest upsampling of a patch mask to a finer grid.

    Args:
        mask: [BN, 1, h, w] bool (or any dtype) on the patch grid.
        size: (H', W') target size.
        factor: target cells per mask cell along (y, x) (e.g. 8 for a stride-4 feature of a
            32-px patch mask). Default: ``H' // h``, ``W' // w``, which must then be exact.

    Returns:
        [BN, 1, H', W'], same dtype: each mask cell repeated ``factor`` times per axis, cropped
        to ``size`` (the last row / column is repeated if the repeated grid is smaller).
    """
    if mask.dim() != 4:
        raise ValueError(f"mask: expected [BN, 1, h, w], got shape {tuple(mask.shape)}")
    h, w = mask.shape[-2:]
    H, W = int(size[0]), int(size[1])
    if factor is None:
        if H % h or W % w:
            raise ValueError(f"size={(H, W)}: not a multiple of the mask grid {(h, w)}; pass factor explicitly")
        fy, fx = H // h, W // w
    elif isinstance(factor, int):
        fy = fx = factor
    else:
        fy, fx = (int(f) for f in factor)
    if fy < 1 or fx < 1:
        raise ValueError(f"factor={factor}: expected positive ints")
    out = mask.repeat_interleave(fy, dim=2).repeat_interleave(fx, dim=3)[:, :, :H, :W]
    if out.shape[2] < H or out.shape[3] < W:  # target slightly larger than the patch grid covers
        ry = torch.arange(H, device=mask.device).clamp_max(out.shape[2] - 1)
        rx = torch.arange(W, device=mask.device).clamp_max(out.shape[3] - 1)
        out = out[:, :, ry][:, :, :, rx]
    return out


def mask_to_pixels(mask: torch.Tensor, image_hw: Sequence[int], patch_size: int = 32) -> torch.Tensor:
    """[BN, 1, h, w] patch mask -> [BN, 1, H, W] pixel mask of an H x W image (True = visible)."""
    return upsample_mask(mask, image_hw, patch_size)


class ImagePatchMask:
    """Random patch mask per camera view.

    Args:
        ratio: fraction of patches masked per view, in (0, 1).
        patch_size: patch edge in pixels (the backbone's deepest stride, 32 for ConvNeXt).
    """

    def __init__(self, ratio: float = 0.3, patch_size: int = 32):
        ratio = float(ratio)
        if not 0.0 < ratio < 1.0:
            raise ValueError(f"mask.ratio={ratio}: expected a value in (0, 1)")
        if int(patch_size) != patch_size or patch_size <= 0:
            raise ValueError(f"mask.patch_size={patch_size}: expected a positive int")
        self.ratio = ratio
        self.patch_size = int(patch_size)

    def grid_shape(self, image_hw: Sequence[int]) -> tuple[int, int]:
        """Patch grid (ceil(H / patch), ceil(W / patch)) of an H x W image."""
        H, W = int(image_hw[0]), int(image_hw[1])
        if H <= 0 or W <= 0:
            raise ValueError(f"image_hw={(H, W)}: expected positive sizes")
        return math.ceil(H / self.patch_size), math.ceil(W / self.patch_size)

    def num_masked(self, image_hw: Sequence[int]) -> int:
        """Patches masked per view: round(ratio * n_patches) (round half to even)."""
        h, w = self.grid_shape(image_hw)
        return round(self.ratio * h * w)

    def __call__(
        self,
        batch_views: int,
        image_hw: Sequence[int],
        generator: torch.Generator,
        device: torch.device | str | None = None,
    ) -> torch.Tensor:
        """Draw one mask per view.

        Args:
            batch_views: BN, number of camera views (batch x cameras, flattened).
            image_hw: (H, W) pixels.
            generator: source of randomness (its device is where the scores are drawn).
            device: device of the result (default: the generator's).

        Returns:
            [BN, 1, ceil(H / patch), ceil(W / patch)] bool, True = visible; exactly
            ``num_masked(image_hw)`` False per view.
        """
        if batch_views < 0:
            raise ValueError(f"batch_views={batch_views}: expected >= 0")
        h, w = self.grid_shape(image_hw)
        n = h * w
        n_mask = self.num_masked(image_hw)
        # a uniformly random subset per view: the n_mask patches with the lowest random rank
        score = torch.rand(batch_views, n, generator=generator, device=generator.device)
        rank = torch.argsort(torch.argsort(score, dim=1), dim=1)
        visible = rank >= n_mask
        device = generator.device if device is None else device
        return visible.view(batch_views, 1, h, w).to(device)

    def pixels(self, visible: torch.Tensor, image_hw: Sequence[int]) -> torch.Tensor:
        """The [BN, 1, H, W] pixel-resolution version of a mask from ``__call__``."""
        return mask_to_pixels(visible, image_hw, self.patch_size)
