"""Chamfer distance between batched, padded point sets (plain torch, no compiled kernels).

Shapes: N sets; set n has up to K predicted points ``x[n]`` and up to M target points ``y[n]``, padding marked by
the masks. The distance of one set is the mean over its valid x points of the squared distance to the nearest valid
y point plus the same from y to x (the L2 Chamfer of GD-MAE / Voxel-MAE and pytorch3d's default), or of the
plain distances with ``squared=False``. Symmetric in (x, y). Memory is N x K x M distances.
"""
from __future__ import annotations

import torch


def chamfer_distance(
    x: torch.Tensor,
    y: torch.Tensor,
    x_mask: torch.Tensor | None = None,
    y_mask: torch.Tensor | None = None,
    squared: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-set Chamfer distance.

    Args:
        x: [N, K, D] first point sets (e.g. predictions).
        y: [N, M, D] second point sets (e.g. targets).
        x_mask, y_mask: [N, K] / [N, M] bool, True = a real point (None = all real).
        squared: squared Euclidean distances (default) or plain ones.

    Returns:
        (distance [N], defined [N] bool): a set is defined when both sides have a point; undefined sets give 0.
    """
    if x.dim() != 3 or y.dim() != 3 or x.shape[0] != y.shape[0] or x.shape[2] != y.shape[2]:
        raise ValueError(f"chamfer_distance: expected x [N, K, D] and y [N, M, D], got {list(x.shape)} and {list(y.shape)}")
    N, K, _ = x.shape
    M = y.shape[1]
    x_mask = torch.ones(N, K, dtype=torch.bool, device=x.device) if x_mask is None else x_mask.bool()
    y_mask = torch.ones(N, M, dtype=torch.bool, device=y.device) if y_mask is None else y_mask.bool()
    if x_mask.shape != (N, K) or y_mask.shape != (N, M):
        raise ValueError(f"chamfer_distance: masks {list(x_mask.shape)}, {list(y_mask.shape)} do not match "
                         f"[N, K] = {[N, K]} and [N, M] = {[N, M]}")
    d = (x[:, :, None, :] - y[:, None, :, :]).pow(2).sum(-1)  # [N, K, M]
    if not squared:
        d = d.clamp_min(1e-12).sqrt()  # clamp: a finite gradient at coincident points
    inf = torch.finfo(d.dtype).max
    d = d.masked_fill(~(x_mask[:, :, None] & y_mask[:, None, :]), inf)
    x_to_y = d.amin(2)  # [N, K]
    y_to_x = d.amin(1)  # [N, M]
    nx, ny = x_mask.sum(1), y_mask.sum(1)
    defined = (nx > 0) & (ny > 0)
    zero = d.new_zeros(())
    a = torch.where(x_mask & defined[:, None], x_to_y, zero).sum(1) / nx.clamp_min(1)
    b = torch.where(y_mask & defined[:, None], y_to_x, zero).sum(1) / ny.clamp_min(1)
    return a + b, defined
