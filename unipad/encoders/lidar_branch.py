"""The LiDAR modality branch: points -> input voxels -> block mask -> sparse encoder -> dense 3D stage -> volume.

Masked voxels are dropped before the sparse encoder (the paper's "visible areas are obtained by
removing the information within the masked regions"), or, with a mask that keeps them
(``mask=voxel_random``, ``keep_masked``: :mod:`unipad.masking.voxel_random`), handed to the encoder with their
rows marked, and the encoder replaces their features by its learnable mask token (``encoder=spunet_v1m1``;
PonderV2's outdoor pre-training). The dense 3D stage (``dense``; the official
model's SECOND3D + 3D FPN) then runs over the whole unified volume, so masked regions are filled from
their context by the encoder itself, which is what fine-tuning inherits. ``zero_masked=True`` (an
ablation; off by default, as in the official code) sets the masked blocks to zero in the branch's
output, so only the projection and the field can fill them.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import VolumeGrid, voxelize
from unipad.masking.point_blocks import BlockPointMask
from unipad.types import BranchOutput, SensorBatch, VoxelVolume


def check_mask_block_size(block_size: Sequence[int], input_stride: Sequence[int], unified_shape_zyx: Sequence[int],
                          mask_key: str = "mask", stride_key: str = "encoder.input_stride") -> None:
    """A LiDAR mask's block (x, y, z input voxels) covers whole unified voxels and tiles the unified grid, so the
    masked map lands on it; else a one-line ValueError naming ``{mask_key}.block_size``."""
    for axis, b, s, n in zip("xyz", block_size, input_stride, unified_shape_zyx[::-1]):
        b, s = int(b), int(s)
        if b < 1 or b % s:
            raise ValueError(f"{mask_key}.block_size.{axis}={b}: expected a multiple of {stride_key}.{axis}={s} "
                             "(a block must cover whole unified voxels)")
        if n % (b // s):
            raise ValueError(f"{mask_key}.block_size.{axis}={b}: {b // s} unified voxels per block do not divide "
                             f"the unified grid's {n} along {axis}")


class LidarBranch(nn.Module):
    """Masked LiDAR points to a dense volume on the unified grid.

    Args:
        grid: the unified output grid (``VolumeGrid``).
        encoder: sparse backbone + neck mapping ``Voxels`` on the input grid to [B, C, Z, Y, X].
        input_stride: input voxels per unified voxel along (x, y, z).
        mask: LiDAR mask applied in training and validation (``BlockPointMask``, or ``RandomVoxelMask``: with
            ``keep_masked`` the encoder must have a mask token, ``mtoken``), or None for fine-tuning.
        point_features: number of point columns fed to the encoder (the first columns of ``points``:
            x, y, z, intensity = 4; + time lag = 5).
        dense: dense 3D stage on the encoder's volume ([B, C, Z, Y, X] -> [B, C', Z, Y, X], e.g.
            :class:`unipad.encoders.dense3d.DenseStage3D`), or None (the sparse encoder's volume as is).
        zero_masked: set the masked unified voxels of the sparse encoder's volume to zero, before the dense
            stage (ablation; default off, as the official code). Before, not after: only non-empty blocks
            are masked, so zeros in the branch output would mark exactly the occupied masked voxels (a
            free occupancy map of what the model should complete); before the dense stage they only
            remove what the sparse convolutions spread into masked blocks, and the dense stage fills them.
    """

    def __init__(
        self,
        grid: VolumeGrid,
        encoder: nn.Module,
        input_stride: list[int],
        mask: BlockPointMask | None = None,
        point_features: int = 4,
        dense: nn.Module | None = None,
        zero_masked: bool = False,
        max_points_per_voxel: int | None = None,
        max_voxels: Sequence[int] | None = None,
    ):
        super().__init__()
        # the official hard voxelisation's caps (None = none): points per input voxel, and input voxels per frame
        # as [training, evaluation] (geometry.voxelize)
        if max_voxels is not None and len(max_voxels) != 2:
            raise ValueError(f"max_voxels={list(max_voxels)}: expected [training, evaluation] caps, e.g. [120000, 160000]")
        self.max_points_per_voxel = max_points_per_voxel
        self.max_voxels = None if max_voxels is None else [int(v) for v in max_voxels]
        self.grid = grid
        self.input_grid = grid.scaled(input_stride)
        self.encoder = encoder
        self.dense = dense
        self.zero_masked = bool(zero_masked)
        self.mask = mask
        self.point_features = int(point_features)
        if dense is not None:
            if getattr(dense, "in_channels", encoder.out_channels) != encoder.out_channels:
                raise ValueError(
                    f"dense.in_channels={dense.in_channels}: expected the encoder's out_channels={encoder.out_channels}"
                )
            _, Y, X = grid.shape_zyx
            bad = [f for f in getattr(dense, "total_strides", [1]) if Y % f or X % f]
            if bad:
                raise ValueError(
                    f"dense.strides: total stride {bad[0]} does not divide the unified grid (Y, X) = ({Y}, {X}); "
                    "choose strides that divide it"
                )
        if mask is not None:
            check_mask_block_size(mask.block_size, input_stride, grid.shape_zyx)
            self.block_factor = [b // s for b, s in zip(mask.block_size, input_stride)]
            if getattr(mask, "keep_masked", False) and not isinstance(getattr(encoder, "mtoken", None), nn.Parameter):
                raise ValueError(
                    f"mask.keep_masked=true: the LiDAR encoder {type(encoder).__name__} has no mask token for the kept "
                    "masked voxels (encoder=spunet_v1m1 has one), or set mask.keep_masked=false to drop them"
                )

    @property
    def out_channels(self) -> int:
        return self.encoder.out_channels if self.dense is None else self.dense.out_channels

    def export_parts(self) -> dict[str, nn.Module]:
        """Parts for fine-tuning: the sparse backbone with its multi-scale neck, and the dense 3D stage."""
        parts = {"lidar_encoder": self.encoder}
        if self.dense is not None:
            parts["lidar_dense_encoder"] = self.dense
        return parts

    def forward(self, batch: SensorBatch, generator: torch.Generator | None = None) -> BranchOutput:
        if batch.points.shape[1] < self.point_features:
            raise ValueError(
                f"points have {batch.points.shape[1]} columns; encoder expects point_features={self.point_features}"
            )
        cap = None if self.max_voxels is None else self.max_voxels[0 if self.training else 1]
        voxels = voxelize(batch.points[:, : self.point_features], batch.points_batch, self.input_grid, batch.batch_size,
                          max_points=self.max_points_per_voxel, max_voxels=cap)
        masked = token_rows = None
        if self.mask is not None:
            if generator is None:
                raise ValueError("LidarBranch: a torch.Generator is required when masking is enabled")
            res = self.mask(voxels, generator)
            voxels = res.visible
            token_rows = getattr(res, "token_rows", None)  # kept masked voxels (RandomVoxelMask, keep_masked)
            fx, fy, fz = self.block_factor
            masked = res.masked_blocks.repeat_interleave(fz, 1).repeat_interleave(fy, 2).repeat_interleave(fx, 3)
        features = self.encoder(voxels) if token_rows is None else self.encoder(voxels, token_rows=token_rows)
        if masked is not None and self.zero_masked:
            features = features * (~masked)[:, None].to(features.dtype)
        if self.dense is not None:
            features = self.dense(features)
        return BranchOutput(VoxelVolume(features, self.grid), masked)
