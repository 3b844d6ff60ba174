"""Dense 3D convolution with a faster weight gradient on CPU for kernels deeper than one voxel along z.

:class:`Conv3d` is ``torch.nn.Conv3d`` (same parameters, state-dict keys, initialisation and forward
values). On CPU, for a kernel of depth kz > 1 (stride and dilation 1 along z, groups 1, zero padding),
its backward computes the weight gradient as kz 2D weight gradients: slice j of the kernel along z sees
the input shifted by j along z, so with (batch, z) folded into the 2D batch,

    dW[:, :, j] = conv2d_weight_grad(x_pad[:, :, j : j + Z_out] as [B * Z_out, C, Y, X],
                                     dy as [B * Z_out, O, Y_out, X_out]).

oneDNN's 3D weight gradient on the flat volumes used here (Z = 4-5 slices) runs at about a third of its
forward rate; the 2D one at close to it (docs/benchmarks.md, "Where a step goes": the projection conv's
weight gradient 57 -> 32 ms at the CPU preset, its stage's backward in the step 0.082 -> 0.057 s). The input gradient is torch's own. Other devices and configurations
take ``nn.Conv3d``'s path unchanged. Once differentiable (no double backward through the weight gradient).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = ["Conv3d", "conv3d_weight_grad"]


def conv3d_weight_grad(x: torch.Tensor, grad_out: torch.Tensor, weight: torch.Tensor, stride: tuple,
                       padding: tuple, dilation: tuple) -> torch.Tensor:
    """Weight gradient of a conv3d (groups 1, stride and dilation 1 along z) as kz 2D weight gradients.

    x [B, C, Z, Y, X], grad_out [B, O, Z_out, Y_out, X_out], weight [O, C, kz, ky, kx] (its shape is used)
    -> [O, C, kz, ky, kx]."""
    b, c = x.shape[:2]
    o, _, kz = weight.shape[:3]
    pz, zo = padding[0], grad_out.shape[2]
    xp = F.pad(x, (0, 0, 0, 0, pz, pz)) if pz else x
    g2 = grad_out.transpose(1, 2).reshape(b * zo, o, *grad_out.shape[3:])
    out = x.new_empty(weight.shape)
    for j in range(kz):
        xs = xp[:, :, j : j + zo].transpose(1, 2).reshape(b * zo, c, *x.shape[3:])
        out[:, :, j] = torch.ops.aten.convolution_backward(
            g2, xs, weight[:, :, j].contiguous(), None, list(stride[1:]), list(padding[1:]), list(dilation[1:]),
            False, [0, 0], 1, [False, True, False],
        )[1]
    return out


class _Conv3dFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, stride, padding, dilation):
        ctx.conf = (stride, padding, dilation)
        ctx.dtypes = (x.dtype, weight.dtype, None if bias is None else bias.dtype)
        device = x.device.type
        if torch.is_autocast_enabled(device):  # conv3d runs in the autocast dtype: do the cast here, save its result
            dt = torch.get_autocast_dtype(device)
            x, weight = x.to(dt), weight.to(dt)
            bias = None if bias is None else bias.to(dt)
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        with torch.autocast(device, enabled=False):
            return F.conv3d(x, weight, bias, stride, padding, dilation)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, weight = ctx.saved_tensors
        stride, padding, dilation = ctx.conf
        grad_out = grad_out.to(x.dtype).contiguous()
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad_out, x, weight, None, list(stride), list(padding), list(dilation), False, [0, 0, 0], 1,
                [True, False, False],
            )[0]
        if ctx.needs_input_grad[1]:
            grad_w = conv3d_weight_grad(x, grad_out, weight, stride, padding, dilation)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad_out.sum((0, 2, 3, 4))
        dx, dw, db = ctx.dtypes  # gradients in the dtypes of the inputs (autocast's casts are differentiable too)
        grad_x = None if grad_x is None else grad_x.to(dx)
        grad_w = None if grad_w is None else grad_w.to(dw)
        grad_b = None if grad_b is None else grad_b.to(db)
        return grad_x, grad_w, grad_b, None, None, None


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` with the z-sliced weight gradient where it applies (see the module docstring).

    Input [B, C_in, Z, Y, X] -> [B, C_out, Z', Y', X'], exactly as ``nn.Conv3d``.
    """

    def _sliced_backward(self, x: torch.Tensor) -> bool:
        return (
            x.device.type == "cpu"
            and x.dim() == 5
            and self.kernel_size[0] > 1
            and self.stride[0] == 1
            and self.dilation[0] == 1
            and self.groups == 1
            and self.padding_mode == "zeros"
            and not isinstance(self.padding, str)
            and torch.is_grad_enabled()
            and self.weight.requires_grad
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._sliced_backward(x):
            return _Conv3dFn.apply(x, self.weight, self.bias, self.stride, self.padding, self.dilation)
        return super().forward(x)
