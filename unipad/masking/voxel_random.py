"""Per-voxel random mask: a random subset of the input voxels, dropped or kept with the encoder's mask token.

Per frame, exactly ``round(ratio * V_frame)`` of its V_frame input voxels are masked, uniformly at random (the
draws come from the ``torch.Generator`` handed in, so a seed fixes them). Two modes:

- ``keep_masked=False``: the masked voxels are removed before the encoder, as UniPAD's ``SpUNetBase``
  (``projects/mmdet3d_plugin/models/pts_encoder/sparse_unet.py``, ``mae_cfg``: per frame
  ``round(V (1 - mask_ratio))`` voxels kept by ``sparse_utils.random_masking``, the rest dropped).
- ``keep_masked=True``: the masked voxels stay in the sparse tensor at their sites and are marked
  (``VoxelMaskResult.token_rows``); the encoder replaces their input features by its learnable mask token
  (``SpUNetV1m1Encoder.mtoken``), as PonderV2's ``PonderOutdoor-v2`` does (``feat[~grid_mask] = self.mtoken``,
  ``ponder/models/ponder/ponder_outdoor_base.py``). There the unit masked is a block of ``size`` = 8 grid voxels per
  axis (0.8 m at its 0.1 m pre-training grid), not one voxel; here it is one voxel.

The masked map (``masked_blocks``, what the LiDAR branch returns as ``BranchOutput.masked`` on the unified grid):
cells of ``block_size`` input voxels (default one unified voxel, ``${encoder.input_stride}``); a cell is masked
when every occupied input voxel in it is masked, i.e. the encoder saw none of its points' features. A partly
masked cell counts as visible (it holds seen points), and empty cells are never masked, as in ``BlockPointMask``.
With ``keep_masked`` the masked voxels' sites (their occupancy at the input resolution) remain visible to the
encoder, as in PonderV2: the map then marks cells whose features, not whose geometry, were hidden. The rendering
loss itself uses every ray, masked or not (as both official codes); the map feeds the validation split of the depth
metrics into masked / visible rays, ``branches.lidar.zero_masked`` and ``pretext=mae``.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from unipad.geometry import Voxels
from unipad.masking.point_blocks import BlockPointMask, PointMaskResult, random_subset


@dataclass
class VoxelMaskResult(PointMaskResult):
    """``PointMaskResult`` plus the rows the encoder gives its mask token.

    Attributes:
        token_rows: [V_visible] bool over ``visible``'s rows, True = a masked voxel kept for the mask token;
            None when the masked voxels were dropped (``keep_masked=False``).
    """

    token_rows: torch.Tensor | None = None


class RandomVoxelMask(BlockPointMask):
    """Mask random input voxels (see the module doc).

    Args:
        ratio: fraction of each frame's input voxels to mask, in (0, 1).
        block_size: cell of the returned masked map, input voxels per axis (x, y, z); a multiple of the encoder's
            ``input_stride`` dividing the input grid (the point-block mask's rule). Not the masking unit.
        keep_masked: keep the masked voxels for the encoder's mask token (True) or drop them (False).
    """

    def __init__(self, ratio: float = 0.8, block_size: Sequence[int] = (8, 8, 8), keep_masked: bool = True):
        super().__init__(ratio, block_size)
        if not isinstance(keep_masked, bool):
            raise ValueError(f"mask.keep_masked={keep_masked}: expected true or false")  # noqa: TRY004 - a config value
        self.keep_masked = keep_masked

    def __call__(self, voxels: Voxels, generator: torch.Generator) -> VoxelMaskResult:
        """Mask ``voxels`` (coords [V, 4] (b, z, y, x)) with randomness from ``generator``."""
        Zb, Yb, Xb = self.block_shape(voxels.spatial_shape)
        B = int(voxels.batch_size)
        masked = random_subset(voxels.coords[:, 0].long(), B, self.ratio, generator)  # [V]
        cell = self.block_keys(voxels.coords, (Zb, Yb, Xb))
        cells = torch.zeros(B * Zb * Yb * Xb, dtype=torch.bool, device=cell.device)
        cells[cell] = True  # occupied ...
        cells[cell[~masked]] = False  # ... with no visible voxel
        shape = tuple(voxels.spatial_shape)
        if self.keep_masked:  # every row stays; the masked ones get the encoder's token
            visible, keep, token_rows = Voxels(voxels.features, voxels.coords, shape, B), torch.ones_like(masked), masked
        else:
            keep, token_rows = ~masked, None
            visible = Voxels(voxels.features[keep], voxels.coords[keep], shape, B)
        return VoxelMaskResult(visible, cells.view(B, Zb, Yb, Xb), (Zb, Yb, Xb), keep, token_rows=token_rows)
