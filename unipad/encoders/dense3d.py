"""Dense 3D stage of the LiDAR encoder: a multi-stride 3D backbone and a 3D FPN back to the unified grid.

The sparse encoder only computes features where input voxels exist, so masked (dropped) regions stay
empty. This stage runs dense convolutions over the whole unified volume, so features spread from the
visible context into the masked and empty regions: the part of the encoder that learns completion in
pre-training and is transferred to fine-tuning. Structure (the official LiDAR model's SECOND3D + SECOND3DFPN):

* backbone: stages l = 0..L-1, each a Conv3d with kernel ``kernel`` (default (1, 3, 3): z, y, x) and
  stride (1, s_l, s_l), then ``layers[l]`` Conv3d of the same kernel and stride 1; every conv is followed
  by BatchNorm3d (eps 1e-3, momentum 0.01) and ReLU. ``cascade=False`` (official): every stage reads the
  input volume and ``strides`` are absolute; ``cascade=True``: stage l reads stage l-1 and strides are
  relative to it.
* FPN: stage l's output is brought back to the unified grid by a ConvTranspose3d with kernel = stride
  (1, f_l, f_l) (a 1x1x1 Conv3d where f_l = 1), BN + ReLU, to ``out_channels``; the levels are summed.

Input and output are [B, C, Z, Y, X] on the unified grid (Z is never strided). Y and X must be
divisible by the largest total stride.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from unipad.encoders.lidar_voxelnet import set_bn_momentum
from unipad.ops.dense_conv import Conv3d

__all__ = ["DenseStage3D"]


def _bn3d(channels: int) -> nn.BatchNorm3d:
    return nn.BatchNorm3d(channels, eps=1e-3, momentum=0.01)


def _conv_bn_relu(c_in: int, c_out: int, kernel: tuple[int, int, int], stride: int) -> list[nn.Module]:
    padding = tuple(k // 2 for k in kernel)
    return [Conv3d(c_in, c_out, kernel, stride=(1, stride, stride), padding=padding, bias=False), _bn3d(c_out),
            nn.ReLU(inplace=True)]


class DenseStage3D(nn.Module):
    """Dense multi-stride 3D backbone + 3D FPN on the unified volume.

    Args:
        in_channels: C_in of the sparse encoder's dense output.
        channels: output channels of each backbone stage (official: 128, 256, 512).
        layers: extra convs per stage after its first (strided) conv (official: 5, 5, 5).
        strides: stride of each stage in y and x (official: 1, 2, 4; absolute unless ``cascade``).
        out_channels: channels of the fused output volume (official: 256).
        kernel: conv kernel (z, y, x), odd sizes (official: (1, 3, 3)).
        cascade: stages in sequence (strides relative) instead of in parallel on the input (official: False).
        bn_momentum: momentum of every BatchNorm (official 0.01; short CPU runs need ~0.1, see
            :mod:`unipad.encoders.lidar_voxelnet`).
    """

    def __init__(
        self,
        in_channels: int,
        channels: Sequence[int] = (128, 256, 512),
        layers: Sequence[int] = (5, 5, 5),
        strides: Sequence[int] = (1, 2, 4),
        out_channels: int = 256,
        kernel: Sequence[int] = (1, 3, 3),
        cascade: bool = False,
        bn_momentum: float = 0.01,
    ):
        super().__init__()
        channels, layers, strides = [int(c) for c in channels], [int(n) for n in layers], [int(s) for s in strides]
        kernel = tuple(int(k) for k in kernel)
        if not channels or len(layers) != len(channels) or len(strides) != len(channels):
            raise ValueError(
                f"dense3d: channels={channels}, layers={layers}, strides={strides}: expected three lists of the same "
                "non-zero length (one entry per stage)"
            )
        if min(channels) < 1 or min(layers) < 0 or min(strides) < 1 or int(in_channels) < 1 or int(out_channels) < 1:
            raise ValueError(
                f"dense3d: in_channels={in_channels}, channels={channels}, layers={layers}, strides={strides}, "
                f"out_channels={out_channels}: expected positive channels and strides, layers >= 0"
            )
        if len(kernel) != 3 or any(k < 1 or k % 2 == 0 for k in kernel):
            raise ValueError(f"dense3d.kernel={list(kernel)}: expected 3 odd sizes (z, y, x)")
        self.in_channels, self.out_channels, self.cascade = int(in_channels), int(out_channels), bool(cascade)
        # total stride of each stage's output relative to the input grid
        self.total_strides = [math.prod(strides[: l + 1]) for l in range(len(strides))] if cascade else strides
        self.stages = nn.ModuleList()
        c_prev = self.in_channels
        for c, n, s in zip(channels, layers, strides):
            c_in = c_prev if cascade else self.in_channels
            mods = _conv_bn_relu(c_in, c, kernel, s)
            for _ in range(n):
                mods += _conv_bn_relu(c, c, kernel, 1)
            self.stages.append(nn.Sequential(*mods))
            c_prev = c
        self.lateral = nn.ModuleList()
        for c, f in zip(channels, self.total_strides):
            up = (nn.Conv3d(c, self.out_channels, 1, bias=False) if f == 1 else
                  nn.ConvTranspose3d(c, self.out_channels, (1, f, f), stride=(1, f, f), bias=False))
            self.lateral.append(nn.Sequential(up, _bn3d(self.out_channels), nn.ReLU(inplace=True)))
        set_bn_momentum(self, bn_momentum)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        """[B, in_channels, Z, Y, X] -> [B, out_channels, Z, Y, X] (same grid)."""
        if volume.dim() != 5 or volume.shape[1] != self.in_channels:
            raise ValueError(f"dense3d: expected a volume [B, {self.in_channels}, Z, Y, X], got {list(volume.shape)}")
        Y, X = volume.shape[-2:]
        f_max = max(self.total_strides)
        if Y % f_max or X % f_max:
            raise ValueError(
                f"dense3d: volume (Y, X) = ({Y}, {X}) is not divisible by the largest stride {f_max} "
                "(choose dense3d.strides that divide the unified grid)"
            )
        out, x = None, volume
        for stage, lateral in zip(self.stages, self.lateral):
            y = stage(x if self.cascade else volume)
            x = y
            up = lateral(y)
            out = up if out is None else out + up
        return out
