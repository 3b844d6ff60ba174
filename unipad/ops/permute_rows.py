"""Row permutation with a gather backward: ``x.index_select(0, idx)`` for a permutation ``idx``.

:func:`permute_rows` equals ``x[idx]`` (values and gradient; its reference, tests/unit/ops/test_permute_rows.py),
but its backward gathers with the inverse permutation: autograd's ``x[idx]`` backward scatters with
``index_put``, several times slower on CPU. The SDF field uses it to put its outputs, computed in base-voxel
order, back in the rays' order.
"""
from __future__ import annotations

import torch

__all__ = ["permute_rows"]


class _PermuteRowsFn(torch.autograd.Function):
    """x.index_select(0, idx) for a permutation idx with inverse inv; the backward gathers with inv."""

    @staticmethod
    def forward(ctx, x, idx, inv):
        ctx.save_for_backward(inv)
        return x.index_select(0, idx)

    @staticmethod
    def backward(ctx, grad):
        (inv,) = ctx.saved_tensors
        return grad.index_select(0, inv), None, None


def permute_rows(x: torch.Tensor, idx: torch.Tensor, inv: torch.Tensor) -> torch.Tensor:
    """Rows of x [N, ...] in the order idx [N] (a permutation; inv [N] its inverse, inv[idx] = arange(N))."""
    return _PermuteRowsFn.apply(x, idx, inv)
