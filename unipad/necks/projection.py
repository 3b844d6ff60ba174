"""Projection layer on the unified volume: L x (Conv3d k3 -> BN3d -> ReLU).

The paper's "projection layer involving L conv-layers"; the official default is one
layer to 32 channels. Pre-training and fine-tuning each build their own by default.
"""
from __future__ import annotations

from torch import nn

from unipad.ops.dense_conv import Conv3d
from unipad.types import VoxelVolume


class VolumeProjection(nn.Module):
    """Dense 3D convs mapping a [B, C_in, Z, Y, X] volume to [B, C_out, Z, Y, X].

    Args:
        in_channels: channels of the encoder volume.
        out_channels: channels handed to the field (default 32).
        num_layers: L >= 1 conv blocks; the first maps in -> out, the rest out -> out.
        kernel_size: odd kernel size (padding keeps the grid shape).
    """

    def __init__(self, in_channels: int, out_channels: int = 32, num_layers: int = 1, kernel_size: int = 3):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"neck.num_layers={num_layers}: expected at least 1 conv layer")
        if kernel_size % 2 != 1:
            raise ValueError(f"neck.kernel_size={kernel_size}: expected an odd kernel size")
        layers = []
        for i in range(num_layers):
            layers += [
                Conv3d(in_channels if i == 0 else out_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False),
                nn.BatchNorm3d(out_channels),
                nn.ReLU(inplace=True),
            ]
        self.layers = nn.Sequential(*layers)
        self.out_channels = out_channels

    def forward(self, volume: VoxelVolume) -> VoxelVolume:
        return VoxelVolume(self.layers(volume.features), volume.grid)


class IdentityProjection(nn.Module):
    """No projection (the paper's "without projection" ablation): the encoder volume goes to the field as is.

    Args:
        in_channels: channels of the encoder volume.
        out_channels: must equal ``in_channels`` (None = the same); the config states it so the
            renderer can read ``neck.out_channels`` whichever neck is chosen.
    """

    def __init__(self, in_channels: int, out_channels: int | None = None):
        super().__init__()
        if in_channels < 1:
            raise ValueError(f"neck.in_channels={in_channels}: expected >= 1")
        if out_channels is not None and out_channels != in_channels:
            raise ValueError(f"neck.out_channels={out_channels}: an identity neck keeps in_channels={in_channels}")
        self.out_channels = in_channels

    def forward(self, volume: VoxelVolume) -> VoxelVolume:
        if volume.features.shape[1] != self.out_channels:
            raise ValueError(
                f"IdentityProjection: volume has {volume.features.shape[1]} channels, expected {self.out_channels}"
            )
        return volume
