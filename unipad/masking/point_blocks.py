"""Block-wise point mask (UniPAD / GD-MAE style): drop the voxels of random blocks.

The mask lives on the block grid (one block = ``block_size`` input voxels per axis, i.e.
the encoder's output stride, one unified voxel in the paper: 8 x 8 x 8 voxels of
0.075 x 0.075 x 0.2 m = 0.6 x 0.6 x 1.6 m). Per frame, among the blocks that contain at
least one voxel, exactly ``round(ratio * n_nonempty)`` are masked; their voxels are
removed before the encoder. Empty blocks are never marked masked.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from unipad.geometry import Voxels


@dataclass
class PointMaskResult:
    """Output of ``BlockPointMask``.

    Attributes:
        visible: the voxels outside masked blocks (same spatial_shape / batch_size as the input).
        masked_blocks: [B, Zb, Yb, Xb] bool on the block grid, True = masked (only non-empty blocks).
        block_shape: (Zb, Yb, Xb), the block grid size.
        voxel_keep: [V] bool over the input voxels, True = kept in ``visible``.
    """

    visible: Voxels
    masked_blocks: torch.Tensor
    block_shape: tuple[int, int, int]
    voxel_keep: torch.Tensor


def random_subset(frame: torch.Tensor, batch_size: int, ratio: float, generator: torch.Generator) -> torch.Tensor:
    """[N] bool: exactly ``round(ratio * n_b)`` of the n_b items of each frame b, uniformly at random (each frame's
    items ranked by a random score drawn from ``generator``).

    Args:
        frame: [N] long, the frame of each item.
    """
    device = frame.device
    n = torch.bincount(frame, minlength=batch_size)
    n_mask = torch.round(n.double() * ratio).long()
    score = torch.rand(frame.numel(), generator=generator, device=generator.device, dtype=torch.float64)
    order = torch.argsort(frame.to(score.device).double() * 2.0 + score).to(device)  # frame-major, shuffled
    start = torch.cumsum(n, 0) - n
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.numel(), device=device) - start[frame[order]]
    return rank < n_mask[frame]


class BlockPointMask:
    """Mask random blocks of input voxels.

    Args:
        ratio: fraction of non-empty blocks to mask per frame, in (0, 1).
        block_size: block edge in input voxels per axis (x, y, z); must divide the input grid.
    """

    def __init__(self, ratio: float = 0.8, block_size: Sequence[int] = (8, 8, 8)):
        ratio = float(ratio)
        if not 0.0 < ratio < 1.0:
            raise ValueError(f"mask.ratio={ratio}: expected a value in (0, 1)")
        block_size = [int(b) for b in block_size]
        if len(block_size) != 3 or min(block_size) <= 0:
            raise ValueError(f"mask.block_size={block_size}: expected 3 positive ints (x, y, z)")
        self.ratio = ratio
        self.block_size = tuple(block_size)

    def block_shape(self, spatial_shape: Sequence[int]) -> tuple[int, int, int]:
        """Block grid (Zb, Yb, Xb) of an input grid (Z, Y, X)."""
        bzyx = self.block_size[::-1]
        if any(s % b for s, b in zip(spatial_shape, bzyx)):
            raise ValueError(
                f"mask.block_size={list(self.block_size)} (x, y, z): must divide the input grid "
                f"(X, Y, Z) = {list(spatial_shape[::-1])}"
            )
        return tuple(s // b for s, b in zip(spatial_shape, bzyx))

    def block_keys(self, coords: torch.Tensor, block_shape: tuple[int, int, int]) -> torch.Tensor:
        """[V] long: each voxel's block as a frame-major index into [B, Zb, Yb, Xb] (coords [V, 4] (b, z, y, x))."""
        Zb, Yb, Xb = block_shape
        coords = coords.long()
        blk = coords[:, 1:] // torch.tensor(self.block_size[::-1], device=coords.device)
        return ((coords[:, 0] * Zb + blk[:, 0]) * Yb + blk[:, 1]) * Xb + blk[:, 2]

    def __call__(self, voxels: Voxels, generator: torch.Generator) -> PointMaskResult:
        """Mask ``voxels`` (coords [V, 4] (b, z, y, x)) with randomness from ``generator``."""
        Zb, Yb, Xb = self.block_shape(voxels.spatial_shape)
        B = int(voxels.batch_size)
        device = voxels.coords.device
        key = self.block_keys(voxels.coords, (Zb, Yb, Xb))
        blocks, inverse = torch.unique(key, sorted=True, return_inverse=True)  # non-empty, frame-major
        block_masked = random_subset(blocks // (Zb * Yb * Xb), B, self.ratio, generator)
        keep = ~block_masked[inverse]
        masked = torch.zeros(B * Zb * Yb * Xb, dtype=torch.bool, device=device)
        masked[blocks[block_masked]] = True
        visible = Voxels(voxels.features[keep], voxels.coords[keep], tuple(voxels.spatial_shape), B)
        return PointMaskResult(visible, masked.view(B, Zb, Yb, Xb), (Zb, Yb, Xb), keep)
