"""Mask-aware 2D layers (SparK style) for masked image pre-training.

Every layer takes ``(x, visible)``: ``visible`` is a [BN, 1, h, w] bool map at the layer's
OUTPUT resolution (True = visible) or None (plain dense behaviour). Outputs are
re-multiplied by it, so masked positions stay exactly zero through the network (a conv's
bias or a norm's shift would otherwise make them non-zero and let later convolutions
spread that into the visible area). Normalisation statistics use visible positions only:
LayerNorm over channels is per position already; ``MaskedBatchNorm2d`` gathers the visible
positions before computing batch statistics (and updating the running ones).

Explicit modules, no monkey-patching: a network calls them with the right mask.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def apply_mask(x: torch.Tensor, visible: torch.Tensor | None) -> torch.Tensor:
    """Zero the masked positions of a channels-first map.

    Args:
        x: [BN, C, h, w].
        visible: [BN, 1, h, w] bool, or None (returns ``x`` unchanged).
    """
    if visible is None:
        return x
    if visible.shape[0] != x.shape[0] or visible.shape[-2:] != x.shape[-2:]:
        raise ValueError(f"visible: shape {tuple(visible.shape)} does not match features {tuple(x.shape)} (BN, h, w)")
    return x * visible.to(x.dtype)


def apply_mask_channels_last(x: torch.Tensor, visible: torch.Tensor | None) -> torch.Tensor:
    """Same as ``apply_mask`` for a channels-last map x [BN, h, w, C] (visible [BN, 1, h, w])."""
    if visible is None:
        return x
    if visible.shape[0] != x.shape[0] or visible.shape[-2:] != x.shape[1:3]:
        raise ValueError(f"visible: shape {tuple(visible.shape)} does not match channels-last features {tuple(x.shape)}")
    return x * visible.permute(0, 2, 3, 1).to(x.dtype)


class MaskAware:
    """Marker: ``forward(x, visible)`` with ``visible`` at the output resolution."""


class MaskedConv2d(nn.Conv2d, MaskAware):
    """``nn.Conv2d`` whose output is zeroed at masked positions (visible at output resolution)."""

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        return apply_mask(super().forward(x), visible)


class MaskedLayerNorm(nn.LayerNorm, MaskAware):
    """LayerNorm over the last (channel) axis of a channels-last map [BN, h, w, C], re-masked."""

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        return apply_mask_channels_last(super().forward(x), visible)


class MaskedLayerNorm2d(nn.LayerNorm, MaskAware):
    """LayerNorm over channels of a channels-first map [BN, C, h, w] (ConvNeXt's
    ``channels_first`` LN; weight / bias [C]), re-masked."""

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        y = F.layer_norm(x.permute(0, 2, 3, 1), self.normalized_shape, self.weight, self.bias, self.eps)
        return apply_mask(y.permute(0, 3, 1, 2), visible)


class MaskedBatchNorm2d(nn.BatchNorm2d, MaskAware):
    """BatchNorm2d whose statistics (batch and running) come from visible positions only.

    With ``visible=None`` it is exactly ``nn.BatchNorm2d``. Otherwise the M visible
    positions are gathered to [M, C], normalised as a batch of M samples, and scattered
    back; masked positions are exactly zero.
    """

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        if visible is None:
            return super().forward(x)
        apply_mask(x[:, :1], visible)  # shape check only
        keep = visible[:, 0]  # [BN, h, w]
        xl = x.permute(0, 2, 3, 1)  # [BN, h, w, C]
        y = super().forward(xl[keep][:, :, None, None])[:, :, 0, 0]  # [M, C]
        out = xl.new_zeros(xl.shape)
        out[keep] = y
        return out.permute(0, 3, 1, 2)


class MaskedSequential(nn.Sequential):
    """Sequential whose mask-aware members get ``visible``; others are called on ``x`` alone.

    Every member must keep the output resolution of ``visible`` (e.g. a strided conv first,
    then norms / activations at its output resolution).
    """

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:  # type: ignore[override]
        for module in self:
            x = module(x, visible) if isinstance(module, MaskAware) else module(x)
        return x
