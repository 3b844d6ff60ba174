"""Fusing the volumes of several modality branches into one (before the projection layer)."""
from __future__ import annotations

import torch
from torch import nn

from unipad.ops.dense_conv import Conv3d


class SumFusion(nn.Module):
    """Element-wise sum of branch volumes [B, C, Z, Y, X] (all C equal); the official choice."""

    def forward(self, volumes: list[torch.Tensor]) -> torch.Tensor:
        out = volumes[0]
        for v in volumes[1:]:
            if v.shape != out.shape:
                raise ValueError(f"fusion=sum: volume shapes differ {tuple(out.shape)} vs {tuple(v.shape)}")
            out = out + v
        return out


class ConcatFusion(nn.Module):
    """Concatenate branch volumes along channels, then Conv3d k3 + BN + ReLU to ``out_channels``.

    Args:
        in_channels: channels of each branch volume, in branch order (lidar, camera).
        out_channels: fused channels handed to the projection layer.
    """

    def __init__(self, in_channels: list[int], out_channels: int):
        super().__init__()
        self.in_channels = [int(c) for c in in_channels]
        self.conv = nn.Sequential(
            Conv3d(sum(self.in_channels), out_channels, 3, padding=1, bias=False),
            nn.BatchNorm3d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, volumes: list[torch.Tensor]) -> torch.Tensor:
        got = [v.shape[1] for v in volumes]
        if got != self.in_channels:
            raise ValueError(f"fusion=concat: expected branch channels {self.in_channels}, got {got}")
        return self.conv(torch.cat(volumes, dim=1))
