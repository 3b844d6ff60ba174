"""Torch-native sparse 3D conv layers (CPU and CUDA; the reference backend).

Every conv is gather -> matmul -> scatter per kernel offset over a ``KernelMap``
(built by ``unipad.sparse.kernel_map``, applied by ``unipad.sparse.functional``), in one
autograd Function whose backward is the same three steps transposed (tested against dense
conv3d gradients). Semantics follow spconv:

- ``SubMConv3d``: output sites = input sites, kernel centred on each site (odd kernels).
- ``SparseConv3d``: output sites = every output position that at least one input site
  reaches, with the arithmetic of ``torch.nn.functional.conv3d`` for the same
  kernel/stride/padding/dilation (so on the active sites it equals dense conv3d of the
  zero-filled input).
- ``SparseInverseConv3d``: restores the input sites of the ``SparseConv3d`` that shares its
  ``indice_key``, equal to ``conv_transpose3d`` with that conv's stride/padding evaluated at
  those sites.

Weights are stored like spconv 2.x (``[C_out, kz, ky, kx, C_in]``, "KRSC") under the same
parameter names, so state dicts move between this backend and spconv. The dense
equivalents are ``weight.permute(0, 4, 1, 2, 3)`` for conv3d ([C_out, C_in, kz, ky, kx])
and ``weight.permute(4, 0, 1, 2, 3)`` for an inverse conv's conv_transpose3d
([C_in, C_out, kz, ky, kx]).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from unipad.sparse.functional import apply_kernel_map
from unipad.sparse.kernel_map import build_conv_map, build_subm_map
from unipad.sparse.tensor import ConvIndices, KernelMap, SparseTensor, SubMIndices, triple


class SparseModule(nn.Module):
    """Marker base: a module that takes and returns a ``SparseTensor`` (not plain features)."""


class _SparseConvBase(SparseModule):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int], bias: bool):
        super().__init__()
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"in_channels={in_channels}, out_channels={out_channels}: expected positive ints")
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.kernel_size = triple(kernel_size, "kernel_size")
        if min(self.kernel_size) <= 0:
            raise ValueError(f"kernel_size={list(self.kernel_size)}: expected positive sizes")
        self.weight = nn.Parameter(torch.empty(self.out_channels, *self.kernel_size, self.in_channels))
        if bias:
            self.bias = nn.Parameter(torch.empty(self.out_channels))
        else:
            self.register_parameter("bias", None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Same distribution as ``nn.Conv3d``: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in = C_in * K."""
        bound = 1.0 / math.sqrt(self.in_channels * math.prod(self.kernel_size))
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def _check_input(self, x: SparseTensor) -> None:
        if x.features.shape[1] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__}: input has {x.features.shape[1]} channels, expected {self.in_channels}"
            )

    def extra_repr(self) -> str:
        key = getattr(self, "indice_key", None)
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"bias={self.bias is not None}, indice_key={key!r}"
        )


class SubMConv3d(_SparseConvBase):
    """Submanifold sparse conv: output sites = input sites.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        kernel_size: odd int or (kz, ky, kx).
        dilation: int or (dz, dy, dx).
        bias: add a learnable bias.
        indice_key: layers with the same key on the same site set share one kernel map.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        dilation: int | Sequence[int] = 1,
        bias: bool = True,
        indice_key: str | None = None,
    ):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"kernel_size={list(self.kernel_size)}: SubMConv3d needs odd kernel sizes")
        self.dilation = triple(dilation, "dilation")
        self.indice_key = indice_key

    def _kernel_map(self, x: SparseTensor) -> KernelMap:
        rec = x.cache.get(self.indice_key) if self.indice_key is not None else None
        if rec is not None:
            if not isinstance(rec, SubMIndices) or rec.coords is not x.coords:
                raise ValueError(
                    f"indice_key={self.indice_key!r}: already used by a layer on another site set "
                    "(give each resolution / conv its own key)"
                )
            if rec.kernel_size != self.kernel_size or rec.dilation != self.dilation:
                raise ValueError(
                    f"indice_key={self.indice_key!r}: shared by SubM convs with different kernel_size/dilation "
                    f"({list(rec.kernel_size)}/{list(rec.dilation)} vs {list(self.kernel_size)}/{list(self.dilation)})"
                )
            return rec.kmap
        kmap = build_subm_map(x.coords, x.spatial_shape, x.batch_size, self.kernel_size, self.dilation)
        if self.indice_key is not None:
            x.cache[self.indice_key] = SubMIndices(x.coords, self.kernel_size, self.dilation, kmap)
        return kmap

    def forward(self, x: SparseTensor) -> SparseTensor:
        """x: features [V, C_in] -> same sites, features [V, C_out]."""
        self._check_input(x)
        return x.replace_features(apply_kernel_map(x.features, self.weight, self._kernel_map(x), self.bias))


class SparseConv3d(_SparseConvBase):
    """Regular (typically strided) sparse conv: output sites = every position reached.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        kernel_size: int or (kz, ky, kx).
        stride: int or (sz, sy, sx).
        padding: int or (pz, py, px), as in ``conv3d``.
        dilation: int or (dz, dy, dx).
        bias: add a learnable bias.
        indice_key: stores the map so a ``SparseInverseConv3d`` with this key can undo it.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int] = 3,
        stride: int | Sequence[int] = 1,
        padding: int | Sequence[int] = 0,
        dilation: int | Sequence[int] = 1,
        bias: bool = True,
        indice_key: str | None = None,
    ):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        self.stride = triple(stride, "stride")
        self.padding = triple(padding, "padding")
        self.dilation = triple(dilation, "dilation")
        if min(self.stride) <= 0 or min(self.dilation) <= 0 or min(self.padding) < 0:
            raise ValueError(
                f"stride={list(self.stride)}, dilation={list(self.dilation)}, padding={list(self.padding)}: "
                "expected stride, dilation >= 1 and padding >= 0"
            )
        self.indice_key = indice_key

    def _params(self) -> tuple:
        return (self.kernel_size, self.stride, self.padding, self.dilation)

    def _indices(self, x: SparseTensor) -> ConvIndices:
        rec = x.cache.get(self.indice_key) if self.indice_key is not None else None
        if rec is not None:
            same = isinstance(rec, ConvIndices) and rec.in_coords is x.coords
            if not same or (rec.kernel_size, rec.stride, rec.padding, rec.dilation) != self._params():
                raise ValueError(
                    f"indice_key={self.indice_key!r}: already holds another conv's map "
                    "(each SparseConv3d needs its own key unless it repeats the same conv on the same sites)"
                )
            return rec
        out_coords, out_shape, kmap = build_conv_map(
            x.coords, x.spatial_shape, x.batch_size, self.kernel_size, self.stride, self.padding, self.dilation
        )
        rec = ConvIndices(x.coords, x.spatial_shape, out_coords, out_shape, *self._params(), kmap)
        if self.indice_key is not None:
            x.cache[self.indice_key] = rec
        return rec

    def forward(self, x: SparseTensor) -> SparseTensor:
        """x: [V, C_in] on spatial_shape -> [U, C_out] on the conv's output shape."""
        self._check_input(x)
        rec = self._indices(x)
        feats = apply_kernel_map(x.features, self.weight, rec.kmap, self.bias)
        return SparseTensor(feats, rec.out_coords, rec.out_shape, x.batch_size, x.cache)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", stride={self.stride}, padding={self.padding}, dilation={self.dilation}"


class SparseInverseConv3d(_SparseConvBase):
    """Inverse of the ``SparseConv3d`` with the same ``indice_key``: back to its input sites.

    Args:
        in_channels: C_in (channels of the strided conv's output side).
        out_channels: C_out.
        kernel_size: must equal the kernel size of the paired conv.
        indice_key: key of the paired ``SparseConv3d`` (required).
        bias: add a learnable bias.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | Sequence[int],
        indice_key: str,
        bias: bool = True,
    ):
        super().__init__(in_channels, out_channels, kernel_size, bias)
        if not indice_key:
            raise ValueError("indice_key: SparseInverseConv3d needs the key of the SparseConv3d it inverts")
        self.indice_key = indice_key

    def forward(self, x: SparseTensor) -> SparseTensor:
        """x: [U, C_in] on the strided conv's output sites -> [V, C_out] on its input sites."""
        self._check_input(x)
        rec = x.cache.get(self.indice_key)
        if not isinstance(rec, ConvIndices):
            raise ValueError(f"indice_key={self.indice_key!r}: no SparseConv3d with this key ran on this tensor")
        if rec.out_coords is not x.coords:
            raise ValueError(
                f"indice_key={self.indice_key!r}: input sites are not the output sites of that SparseConv3d"
            )
        if rec.kernel_size != self.kernel_size:
            raise ValueError(
                f"kernel_size={list(self.kernel_size)}: the SparseConv3d with indice_key={self.indice_key!r} "
                f"has kernel_size={list(rec.kernel_size)}"
            )
        kmap = rec.kmap.transposed(rec.in_coords.shape[0])
        feats = apply_kernel_map(x.features, self.weight, kmap, self.bias)
        return SparseTensor(feats, rec.in_coords, rec.in_shape, x.batch_size, x.cache)


class SparseSequential(nn.Sequential):
    """Runs ``SparseModule`` children on the tensor and any other module on its features.

    So ``SparseSequential(SubMConv3d(...), nn.BatchNorm1d(C), nn.ReLU())`` is a conv-BN-ReLU
    block, as in spconv.
    """

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        for module in self:
            x = module(x) if isinstance(module, SparseModule) else x.replace_features(module(x.features))
        return x


__all__ = ["SparseModule", "SubMConv3d", "SparseConv3d", "SparseInverseConv3d", "SparseSequential"]
