"""Bilinear sampling of image features with border padding, with a splat for the input gradient on CPU.

:func:`sample_border` is ``F.grid_sample(bilinear, border, align_corners=False)`` on [N, C, h, w] maps at
[N, M, 2] normalised points (its reference; tests/unit/ops/test_border_sample.py); the camera view transforms
sample every FPN level with it. Its input gradient is a splat of the compiled lookup kernels
(:mod:`unipad.ops.native`) where they apply.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from unipad.ops import native

__all__ = ["sample_border"]


class _BorderSampleFn(torch.autograd.Function):
    """``grid_sample`` (bilinear, border, align_corners=False) whose input gradient is a channels-last splat."""

    @staticmethod
    def forward(ctx, features, grid):
        ctx.save_for_backward(grid)
        ctx.shape = features.shape
        out = F.grid_sample(features, grid[:, None], mode="bilinear", padding_mode="border", align_corners=False)
        return out[:, :, 0]

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        (grid,) = ctx.saved_tensors
        n, c, h, w = ctx.shape
        idx, wts = native.border_corners(grid, h, w)  # [N * M, 8] rows of the [N * h * w] table, weights
        rows = grad.to(grid.dtype).transpose(1, 2).reshape(-1, c)  # [N * M, C]
        table = native.splat(n * h * w, idx, [(rows, wts)])
        return table.view(n, h, w, c).permute(0, 3, 1, 2).contiguous(), None


def sample_border(features: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """``F.grid_sample(features, grid[:, None], "bilinear", "border", align_corners=False)[:, :, 0]``:
    features [N, C, h, w], grid [N, M, 2] normalised (x, y) -> [N, C, M], the same values.

    On CPU with the compiled lookup kernels (:mod:`unipad.ops.native`) and a grid without gradient the input
    gradient is a splat into a channels-last table (corner rows and weights from a C kernel): torch's CPU
    ``grid_sampler_2d_backward`` took 26-45 ms per FPN level at the CPU preset's 12 x 16384 points, most on the
    smallest maps, where many points share a cell (docs/benchmarks.md). Equal to it up to summation order.
    """
    if features.device.type == "cpu" and features.requires_grad and not grid.requires_grad \
            and native.usable(features):
        return _BorderSampleFn.apply(features, grid.to(features.dtype).contiguous())
    out = F.grid_sample(features, grid[:, None], mode="bilinear", padding_mode="border", align_corners=False)
    return out[:, :, 0]
