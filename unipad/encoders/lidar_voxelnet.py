"""LiDAR sparse encoder (SECOND / VoxelNet style) with a multi-scale neck to the unified volume.

Input: the (masked) voxels of the fine input grid = unified grid with each voxel split
``input_stride`` times per axis (paper: 0.6 x 0.6 x 1.6 m unified / (8, 8, 8) =
0.075 x 0.075 x 0.2 m input voxels, 1440 x 1440 x 40). Pipeline:

1. stem: SubM 3^3 conv in_channels -> channels[0], BN, ReLU;
2. level l = 0..L-1: level 0 stays at the input resolution; every later level starts with a
   SparseConv3d to channels[l] that halves the axes still coarser than the unified grid
   (kernel 3 / stride 2 / padding 1 there, kernel 1 / stride 1 elsewhere, so the height
   axis is reduced only as far as the unified grid requires; downsampling is done in the
   earliest levels), or a SubM conv when no axis needs halving any more; then
   ``blocks_per_stage`` residual blocks of two SubM 3^3 convs (BN, ReLU);
3. neck (after UVTR's SECOND3DFPN): each of the last ``neck_scales`` levels is brought to the
   unified grid by a sparse conv with kernel = stride = its remaining factor (a linear
   projection if it is already there) to out_channels; the branches are summed on the union
   of their sites, then BN + ReLU on those sites, then scattered into the dense volume.

Masked / empty regions stay exactly zero in the output: every norm and activation acts on
active sites only. BatchNorm uses SECOND's eps=1e-3 and momentum 0.01 (``bn_momentum``: the official
value suits ~10^5 steps; runs of a few hundred steps need ~0.1, or the evaluation-mode running statistics
still hold much of their initial values).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import VolumeGrid, Voxels
from unipad.sparse.backend import get_sparse_backend
from unipad.sparse.tensor import linear_keys, scatter_to_dense, unique_keys


def _bn(channels: int) -> nn.BatchNorm1d:
    return nn.BatchNorm1d(channels, eps=1e-3, momentum=0.01)


def set_bn_momentum(module: nn.Module, momentum: float) -> None:
    """Set the running-statistics momentum of every BatchNorm in ``module`` (in (0, 1])."""
    if not 0.0 < float(momentum) <= 1.0:
        raise ValueError(f"bn_momentum={momentum}: expected a value in (0, 1]")
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.momentum = float(momentum)


class SparseBasicBlock(nn.Module):
    """Residual block: SubM-BN-ReLU-SubM-BN + identity, ReLU (same sites, same channels)."""

    def __init__(self, ops, channels: int, indice_key: str):
        super().__init__()
        self.ops = ops
        self.conv1 = ops.subm(channels, channels, 3, indice_key=indice_key)
        self.bn1 = _bn(channels)
        self.conv2 = ops.subm(channels, channels, 3, indice_key=indice_key)
        self.bn2 = _bn(channels)

    def forward(self, x):
        ops = self.ops
        identity = ops.features(x)
        out = self.conv1(x)
        out = ops.replace_features(out, torch.relu(self.bn1(ops.features(out))))
        out = self.conv2(out)
        return ops.replace_features(out, torch.relu(self.bn2(ops.features(out)) + identity))


class LidarVoxelEncoder(nn.Module):
    """Sparse 3D encoder + multi-scale neck producing the dense unified LiDAR volume.

    Args:
        pc_range: (x0, y0, z0, x1, y1, z1) metres, LiDAR frame.
        voxel_size: (dx, dy, dz) metres of the UNIFIED output voxel.
        input_stride: input voxels per unified voxel in (x, y, z); powers of 2.
        in_channels: F, per-voxel input features (mean of the points' x, y, z, intensity, ...).
        channels: channels of the encoder levels (level 0 at input resolution).
        out_channels: C of the output volume.
        blocks_per_stage: residual SubM blocks per level.
        neck_scales: how many of the last levels the neck sums (1..len(channels)).
        backend: sparse conv backend, "auto" | "torch" | "spconv" (see unipad.sparse).
        bn_momentum: momentum of every BatchNorm (official 0.01; see the module doc).
    """

    def __init__(
        self,
        pc_range: Sequence[float],
        voxel_size: Sequence[float],
        input_stride: Sequence[int] = (8, 8, 8),
        in_channels: int = 5,
        channels: Sequence[int] = (16, 32, 64, 128),
        out_channels: int = 256,
        blocks_per_stage: int = 2,
        neck_scales: int = 3,
        backend: str = "auto",
        bn_momentum: float = 0.01,
    ):
        super().__init__()
        input_stride = [int(s) for s in input_stride]
        if len(input_stride) != 3 or any(s < 1 or s & (s - 1) for s in input_stride):
            raise ValueError(f"input_stride={input_stride}: expected 3 powers of 2 (x, y, z)")
        channels = [int(c) for c in channels]
        if not channels or min(channels) <= 0:
            raise ValueError(f"channels={channels}: expected a non-empty list of positive ints")
        if not 1 <= neck_scales <= len(channels):
            raise ValueError(f"neck_scales={neck_scales}: expected 1..{len(channels)} (len(channels))")
        if blocks_per_stage < 0:
            raise ValueError(f"blocks_per_stage={blocks_per_stage}: expected >= 0")
        self.grid = VolumeGrid(pc_range, voxel_size)
        self.input_grid = self.grid.scaled(input_stride)
        self.input_stride = tuple(input_stride)
        self.out_channels = int(out_channels)
        self.ops = ops = get_sparse_backend(backend)

        stride_zyx = input_stride[::-1]
        n_down = [int(math.log2(s)) for s in stride_zyx]
        stem_conv = ops.subm(in_channels, channels[0], 3, indice_key="subm0")
        self.stem = ops.sequential(stem_conv, _bn(channels[0]), nn.ReLU())
        self.levels = nn.ModuleList()
        factors: list[tuple[int, int, int]] = []
        factor = [1, 1, 1]
        res = 0  # index of the current site set (changes at each strided conv)
        for level, c_out in enumerate(channels):
            c_in = channels[0] if level == 0 else channels[level - 1]
            layers: list[nn.Module] = []
            stride = [2 if level <= n else 1 for n in n_down] if level > 0 else [1, 1, 1]
            if any(s > 1 for s in stride):
                res += 1
                kernel = [3 if s > 1 else 1 for s in stride]
                padding = [1 if s > 1 else 0 for s in stride]
                down = ops.conv(c_in, c_out, kernel, stride, padding, indice_key=f"down{res}")
                layers.append(ops.sequential(down, _bn(c_out), nn.ReLU()))
                factor = [f * s for f, s in zip(factor, stride)]
            elif c_in != c_out:
                widen = ops.subm(c_in, c_out, 3, indice_key=f"subm{res}")
                layers.append(ops.sequential(widen, _bn(c_out), nn.ReLU()))
            layers.extend(SparseBasicBlock(ops, c_out, f"subm{res}") for _ in range(blocks_per_stage))
            self.levels.append(nn.Sequential(*layers))  # each layer maps sparse tensor -> sparse tensor
            factors.append(tuple(factor))
        self.level_factors = factors  # (z, y, x) input voxels per level voxel

        self.neck_levels = list(range(len(channels) - neck_scales, len(channels)))
        self.neck = nn.ModuleList()
        for level in self.neck_levels:
            remain = [s // f for s, f in zip(stride_zyx, factors[level])]
            if remain == [1, 1, 1]:
                self.neck.append(nn.Linear(channels[level], out_channels, bias=False))
            else:
                self.neck.append(ops.conv(channels[level], out_channels, remain, remain, 0))
        self.neck_bn = _bn(out_channels)
        set_bn_momentum(self, bn_momentum)

    def forward_stages(self, voxels: Voxels) -> list:
        """The down path: the sparse tensor after each level (the U-Net's skips).

        Args:
            voxels: coords [V, 4] (b, z, y, x) on ``input_grid``, features [V, in_channels].

        Returns:
            One sparse tensor (the backend's type) per level; level l holds [V_l, channels[l]]
            features; level 0 is at the input resolution, in the row order of ``voxels``.
        """
        if tuple(voxels.spatial_shape) != self.input_grid.shape_zyx:
            raise ValueError(
                f"voxels.spatial_shape={list(voxels.spatial_shape)}: expected the input grid "
                f"(Z, Y, X) = {list(self.input_grid.shape_zyx)} (voxelize with encoder.input_grid)"
            )
        x = self.stem(self.ops.from_voxels(voxels))
        outs = []
        for level in self.levels:
            x = level(x)
            outs.append(x)
        return outs

    def forward(self, voxels: Voxels) -> torch.Tensor:
        """Encode voxels of ``input_grid``: the down path, then the neck onto the unified grid.

        Args:
            voxels: coords [V, 4] (b, z, y, x) on ``input_grid`` (spatial_shape == input_grid.shape_zyx),
                features [V, in_channels].

        Returns:
            [B, out_channels, Z, Y, X] dense volume on the unified grid ``self.grid``; zero at
            sites no input voxel reaches.
        """
        ops = self.ops
        outs = self.forward_stages(voxels)
        Z, Y, X = self.grid.shape_zyx
        unified = (Z, Y, X)
        keys, feats = [], []
        for level, proj in zip(self.neck_levels, self.neck):
            t = outs[level]
            if isinstance(proj, nn.Linear):
                coords, f = ops.coords(t), proj(ops.features(t))
            else:
                t = proj(t)
                coords, f = ops.coords(t), ops.features(t)
            keys.append(linear_keys(coords, unified))
            feats.append(f)
        B = int(voxels.batch_size)
        uniq, inverse = unique_keys(torch.cat(keys), B * Z * Y * X)
        summed = feats[0].new_zeros(uniq.numel(), self.out_channels).index_add_(0, inverse, torch.cat(feats))
        summed = torch.relu(self.neck_bn(summed))
        return scatter_to_dense(summed, uniq, B, unified)

