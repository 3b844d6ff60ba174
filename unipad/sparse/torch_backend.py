"""The torch-native sparse backend: the layer factory that models are written against.

``unipad.sparse.backend.get_sparse_backend`` returns it (or its spconv twin); its layers are
:mod:`unipad.sparse.conv`'s, on ``SparseTensor`` (``unipad.sparse.tensor``).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import Voxels
from unipad.sparse.conv import SparseConv3d, SparseInverseConv3d, SparseSequential, SubMConv3d
from unipad.sparse.tensor import SparseTensor


class TorchSparseBackend:
    """Builds torch-native sparse layers; the API that models are written against.

    The spconv twin is ``unipad.sparse.spconv_backend.SpconvSparseBackend``; both create
    modules with identical parameter names and shapes, so checkpoints load across them.
    """

    name = "torch"

    def subm(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int] = 3,
        indice_key: str | None = None, bias: bool = False,
    ) -> nn.Module:
        return SubMConv3d(in_channels, out_channels, kernel_size, bias=bias, indice_key=indice_key)

    def conv(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int], stride: int | Sequence[int],
        padding: int | Sequence[int] = 0, indice_key: str | None = None, bias: bool = False,
    ) -> nn.Module:
        return SparseConv3d(in_channels, out_channels, kernel_size, stride, padding, bias=bias, indice_key=indice_key)

    def inverse(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int], indice_key: str,
        bias: bool = False,
    ) -> nn.Module:
        return SparseInverseConv3d(in_channels, out_channels, kernel_size, indice_key, bias=bias)

    def sequential(self, *modules: nn.Module) -> nn.Module:
        return SparseSequential(*modules)

    def from_voxels(self, voxels: Voxels) -> SparseTensor:
        return SparseTensor.from_voxels(voxels)

    def features(self, x: SparseTensor) -> torch.Tensor:
        return x.features

    def coords(self, x: SparseTensor) -> torch.Tensor:
        """[V, 4] long (b, z, y, x)."""
        return x.coords

    def spatial_shape(self, x: SparseTensor) -> tuple[int, int, int]:
        return x.spatial_shape

    def replace_features(self, x: SparseTensor, features: torch.Tensor) -> SparseTensor:
        return x.replace_features(features)

    def to_dense(self, x: SparseTensor) -> torch.Tensor:
        return x.to_dense()

    def __repr__(self) -> str:
        return "TorchSparseBackend()"


__all__ = ["TorchSparseBackend"]
