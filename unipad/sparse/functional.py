"""The sparse conv op of the torch-native backend: gather -> matmul -> scatter per kernel tap.

``apply_kernel_map`` convolves site features [V_in, C_in] over a ``KernelMap`` with a KRSC weight
[C_out, kz, ky, kx, C_in] into [V_out, C_out], in one autograd Function whose backward is the same
three steps transposed.
"""
from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from unipad.sparse.tensor import KernelMap


class _GatherMatmulScatter(torch.autograd.Function):
    """out[dst] += in[src] @ W_k per tap, with a hand-written backward of the same three steps.

    Autograd through per-tap views would work too, but it spends ~25 % of the time
    concatenating per-tap products and their gradients (profiled); here every per-tap
    matmul writes straight into one preallocated buffer, forward and backward.
    """

    @staticmethod
    def forward(ctx, features, weight, src, dst, bounds, num_out, identity_offset):
        c_out, c_in = weight.shape[0], weight.shape[-1]
        w = weight.reshape(c_out, -1, c_in)  # [C_out, K, C_in]
        if identity_offset is not None:
            out = features @ w[:, identity_offset].t()
        else:
            out = features.new_zeros(num_out, c_out)
        gathered = features.index_select(0, src)  # [N, C_in]
        prod = features.new_empty(src.numel(), c_out)
        for k in range(len(bounds) - 1):
            a, b = bounds[k], bounds[k + 1]
            if b > a:
                torch.mm(gathered[a:b], w[:, k].t(), out=prod[a:b])
        out.index_add_(0, dst, prod)
        ctx.save_for_backward(features, weight, src, dst, gathered)
        ctx.bounds, ctx.identity_offset = bounds, identity_offset
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        features, weight, src, dst, gathered = ctx.saved_tensors
        bounds, centre = ctx.bounds, ctx.identity_offset
        c_out, c_in = weight.shape[0], weight.shape[-1]
        w = weight.reshape(c_out, -1, c_in)
        need_x, need_w = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_out = grad_out.contiguous()
        g = grad_out.index_select(0, dst)  # [N, C_out]
        grad_w = features.new_zeros(w.shape[1], c_out, c_in) if need_w else None  # [K, C_out, C_in]
        grad_g = features.new_empty(src.numel(), c_in) if need_x else None
        for k in range(len(bounds) - 1):
            a, b = bounds[k], bounds[k + 1]
            if b > a:
                if need_w:
                    torch.mm(g[a:b].t(), gathered[a:b], out=grad_w[k])
                if need_x:
                    torch.mm(g[a:b], w[:, k], out=grad_g[a:b])
        grad_x = None
        if need_x:
            if centre is not None:
                grad_x = grad_out @ w[:, centre]
            else:
                grad_x = features.new_zeros(features.shape)
            grad_x.index_add_(0, src, grad_g)
        if need_w:
            if centre is not None:
                torch.mm(grad_out.t(), features, out=grad_w[centre])
            grad_w = grad_w.transpose(0, 1).reshape(weight.shape)
        return grad_x, grad_w, None, None, None, None, None


def apply_kernel_map(
    features: torch.Tensor, weight: torch.Tensor, kmap: KernelMap, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """Sparse conv of features [V_in, C_in] with KRSC weight [C_out, kz, ky, kx, C_in] -> [V_out, C_out]."""
    c_in = weight.shape[-1]
    if features.shape[1] != c_in:
        raise ValueError(f"features: expected {c_in} channels, got {features.shape[1]}")
    dev = features.device.type
    if torch.is_autocast_enabled(dev):
        # mixed precision: the conv runs in the autocast dtype like a dense conv would (the custom
        # Function's index_add_ needs one dtype), with autocast off inside so nothing is re-cast
        dtype = torch.get_autocast_dtype(dev)
        with torch.autocast(dev, enabled=False):
            return apply_kernel_map(features.to(dtype), weight.to(dtype), kmap,
                                    None if bias is None else bias.to(dtype))
    if features.dtype != weight.dtype:
        raise ValueError(f"features: dtype {features.dtype} differs from the weight's {weight.dtype}")
    out = _GatherMatmulScatter.apply(
        features.contiguous(), weight, kmap.src, kmap.dst, kmap.bounds, kmap.num_out, kmap.identity_offset
    )
    if bias is not None:
        out = out + bias
    return out


__all__ = ["apply_kernel_map"]
