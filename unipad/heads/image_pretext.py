"""Pretext heads of the 2D pre-training stages that stand in for ImageNet-initialised camera backbones.

- :class:`SparKPretext`: SparK's masked image modelling (Tian et al., ICLR 2023), the self-supervised init the
  official camera pre-training starts from: the masked encoder's levels are densified (norm, then a learnable mask
  token at every masked position, then a projection), a light U-Net decoder upsamples from stride 32 to the
  image, and the loss is the per-patch normalised pixel L2 on the masked patches.
- :class:`SemanticPretext`: the supervised stand-in (the official scratch baseline starts from supervised
  ImageNet weights): per-pixel classes of the synthetic cameras from an FPN-style head, cross-entropy.

Both take the backbone's four levels (strides 4, 8, 16, 32; ``encoder.out_indices=[0, 1, 2, 3]``) and return
``{"loss": scalar, ...}``.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from unipad.losses.image import patch_normalized_l2, pixel_cross_entropy
from unipad.masking.image_patches import ImagePatchMask, upsample_mask


def _check_levels(levels: Sequence[torch.Tensor], channels: Sequence[int], who: str) -> None:
    if len(levels) != len(channels):
        raise ValueError(f"{who}: expected {len(channels)} backbone levels (encoder.out_indices=[0, 1, 2, 3]), "
                         f"got {len(levels)}")
    for i, (lv, c) in enumerate(zip(levels, channels)):
        if lv.dim() != 4 or lv.shape[1] != c:
            raise ValueError(f"{who}: level {i}: expected [B, {c}, h, w], got {list(lv.shape)}")


class _UpBlock(nn.Module):
    """SparK's decoder block: 2x transposed conv, then two 3x3 conv + BN + ReLU6 (cin -> cin -> cout)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.up = nn.ConvTranspose2d(cin, cin, kernel_size=4, stride=2, padding=1, bias=True)
        self.conv = nn.Sequential(
            nn.Conv2d(cin, cin, 3, padding=1, bias=False), nn.BatchNorm2d(cin), nn.ReLU6(inplace=True),
            nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU6(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.up(x))


class SparKPretext(nn.Module):
    """SparK densify + light decoder + masked-patch loss.

    Args:
        in_channels: the backbone's channels at strides 4, 8, 16, 32 (fine to coarse).
        mask: the input patch mask (patch = the deepest stride, 32; SparK masks 60 %).
        width: decoder width at stride 32 (default: in_channels[-1]); halves at every upsampling.
    """

    def __init__(self, in_channels: Sequence[int], mask: ImagePatchMask, width: int | None = None):
        super().__init__()
        self.in_channels = [int(c) for c in in_channels]
        if len(self.in_channels) != 4:
            raise ValueError(f"SparKPretext: in_channels={self.in_channels}: expected the 4 levels' channels")
        self.mask = mask
        self.patch = int(mask.patch_size)
        width = int(width or self.in_channels[-1])
        if width < 32 or width % 32:
            raise ValueError(f"SparKPretext: width={width}: expected a multiple of 32 (it halves 5 times)")
        dec = [width // 2**i for i in range(6)]  # stride 32, 16, 8, 4, 2, 1
        coarse_first = self.in_channels[::-1]
        self.norms = nn.ModuleList(nn.BatchNorm2d(c) for c in coarse_first)
        self.mask_tokens = nn.ParameterList(nn.Parameter(torch.zeros(1, c, 1, 1)) for c in coarse_first)
        for t in self.mask_tokens:
            nn.init.trunc_normal_(t, std=0.02)
        self.proj = nn.ModuleList(
            nn.Identity() if (i == 0 and c == dec[0]) else nn.Conv2d(c, dec[i], 1 if i == 0 else 3, padding=0 if i == 0 else 1)
            for i, c in enumerate(coarse_first)
        )
        self.blocks = nn.ModuleList(_UpBlock(dec[i], dec[i + 1]) for i in range(5))
        self.out = nn.Conv2d(dec[-1], 3, 1)

    def densify(self, levels: Sequence[torch.Tensor], visible: torch.Tensor) -> list[torch.Tensor]:
        """Coarse-to-fine decoder inputs: norm, mask token where masked, projection."""
        out = []
        for i, x in enumerate(reversed(list(levels))):
            x = self.norms[i](x)
            vis = upsample_mask(visible, x.shape[-2:], 2**i)
            x = torch.where(vis, x, self.mask_tokens[i].to(x.dtype).expand_as(x))
            out.append(self.proj[i](x))
        return out

    def forward(self, levels: Sequence[torch.Tensor], images: torch.Tensor, visible: torch.Tensor | None,
                semantic: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Args: levels of the masked images; images [B, 3, H, W] normalised (H, W multiples of 32); visible
        [B, 1, H/32, W/32] bool. Returns loss and the reconstruction [B, 3, H, W]."""
        if visible is None:
            raise ValueError("SparKPretext: needs the patch mask the encoder saw (visible)")
        _check_levels(levels, self.in_channels, "SparKPretext")
        skips = self.densify(levels, visible)
        x = None
        for i, block in enumerate(self.blocks):
            if i < 4:
                x = skips[i] if x is None else x + skips[i]
            x = block(x)
        rec = self.out(x)
        if rec.shape != images.shape:
            raise ValueError(f"SparKPretext: reconstruction {list(rec.shape)} != images {list(images.shape)}; "
                             f"the images must be padded to a multiple of {self.patch}")
        return {"loss": patch_normalized_l2(rec, images, visible, self.patch), "reconstruction": rec}


class SemanticPretext(nn.Module):
    """Per-pixel classification head (lateral 1x1 convs, summed at stride 4, 3x3 conv + BN + ReLU, 1x1 to the
    classes, bilinear to the image) with cross-entropy.

    Args:
        in_channels: the backbone's channels at strides 4, 8, 16, 32.
        num_classes: K (the synthetic cameras: 0 = sky + the 16 lidarseg classes = 17).
        width: the head's width.
    """

    mask = None  # supervised: the encoder sees whole images

    def __init__(self, in_channels: Sequence[int], num_classes: int = 17, width: int = 64):
        super().__init__()
        self.in_channels = [int(c) for c in in_channels]
        self.num_classes = int(num_classes)
        if self.num_classes < 2:
            raise ValueError(f"SemanticPretext: num_classes={num_classes}: expected >= 2")
        self.lateral = nn.ModuleList(nn.Conv2d(c, width, 1) for c in self.in_channels)
        self.fuse = nn.Sequential(nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width),
                                  nn.ReLU(inplace=True))
        self.cls = nn.Conv2d(width, self.num_classes, 1)

    def logits(self, levels: Sequence[torch.Tensor], image_hw: Sequence[int]) -> torch.Tensor:
        """[B, K, H, W] class logits."""
        _check_levels(levels, self.in_channels, "SemanticPretext")
        size = levels[0].shape[-2:]
        x = sum(F.interpolate(lat(lv), size=size, mode="bilinear", align_corners=False) if i else lat(lv)
                for i, (lat, lv) in enumerate(zip(self.lateral, levels)))
        return F.interpolate(self.cls(self.fuse(x)), size=tuple(image_hw), mode="bilinear", align_corners=False)

    def forward(self, levels: Sequence[torch.Tensor], images: torch.Tensor, visible: torch.Tensor | None,
                semantic: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """semantic [B, H0, W0] int64 labels of the unpadded image (the padding is not scored). Returns loss, logits
        and the [K, K] confusion counts (rows = ground truth)."""
        if semantic is None:
            raise ValueError("SemanticPretext: the batch has no per-pixel classes (data.load_semantics)")
        if int(semantic.max()) >= self.num_classes or int(semantic.min()) < 0:
            raise ValueError(f"SemanticPretext: labels in [{int(semantic.min())}, {int(semantic.max())}], expected "
                             f"0..{self.num_classes - 1}")
        logits = self.logits(levels, images.shape[-2:])[..., : semantic.shape[-2], : semantic.shape[-1]]
        pred = logits.argmax(1)
        conf = torch.bincount(semantic.reshape(-1) * self.num_classes + pred.reshape(-1),
                              minlength=self.num_classes**2).view(self.num_classes, self.num_classes)
        return {"loss": pixel_cross_entropy(logits, semantic), "logits": logits, "confusion": conf}


__all__ = ["SemanticPretext", "SparKPretext"]
