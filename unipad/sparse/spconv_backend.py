"""spconv (CUDA) backend: spconv.pytorch layers behind the ``TorchSparseBackend`` API.

Selected by ``unipad.sparse.backend.get_sparse_backend`` ("spconv", or "auto" with CUDA and spconv).

spconv is imported lazily (never at module import). Its layers keep weights as
[C_out, kz, ky, kx, C_in] under ``weight``/``bias`` -- the layout the torch backend uses --
so state dicts load across backends. Not exercised by the CPU test suite (no spconv, no
GPU here): on a CUDA machine compare it with the torch backend on the same weights.
spconv 2.x on CPU is unfit for training (its CPU kernels race and are slow), hence CUDA is required.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import Voxels


def import_spconv():
    """spconv.pytorch, or None when it is not installed / fails to import."""
    try:
        import spconv.pytorch as spconv
    except Exception:  # ImportError, or a broken CUDA build raising at import
        return None
    return spconv


class SpconvSparseBackend:
    """Builds spconv.pytorch layers behind the ``TorchSparseBackend`` API (CUDA only)."""

    name = "spconv"

    def __init__(self):
        spconv = import_spconv()
        if spconv is None:
            raise ValueError("backend='spconv': spconv.pytorch is not importable")
        self._sp = spconv

    def __reduce__(self):  # picklable (deepcopy / multiprocessing) without pickling the module object
        return (SpconvSparseBackend, ())

    def subm(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int] = 3,
        indice_key: str | None = None, bias: bool = False,
    ) -> nn.Module:
        return self._sp.SubMConv3d(in_channels, out_channels, kernel_size, bias=bias, indice_key=indice_key)

    def conv(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int], stride: int | Sequence[int],
        padding: int | Sequence[int] = 0, indice_key: str | None = None, bias: bool = False,
    ) -> nn.Module:
        return self._sp.SparseConv3d(
            in_channels, out_channels, kernel_size, stride=stride, padding=padding, bias=bias, indice_key=indice_key
        )

    def inverse(
        self, in_channels: int, out_channels: int, kernel_size: int | Sequence[int], indice_key: str,
        bias: bool = False,
    ) -> nn.Module:
        return self._sp.SparseInverseConv3d(in_channels, out_channels, kernel_size, indice_key=indice_key, bias=bias)

    def sequential(self, *modules: nn.Module) -> nn.Module:
        return self._sp.SparseSequential(*modules)

    def from_voxels(self, voxels: Voxels):
        return self._sp.SparseConvTensor(
            voxels.features, voxels.coords.int(), list(voxels.spatial_shape), int(voxels.batch_size)
        )

    def features(self, x) -> torch.Tensor:
        return x.features

    def coords(self, x) -> torch.Tensor:
        """[V, 4] long (b, z, y, x)."""
        return x.indices.long()

    def spatial_shape(self, x) -> tuple[int, int, int]:
        return tuple(int(s) for s in x.spatial_shape)

    def replace_features(self, x, features: torch.Tensor):
        return x.replace_feature(features)

    def to_dense(self, x) -> torch.Tensor:
        return x.dense()

    def __repr__(self) -> str:
        return "SpconvSparseBackend()"


__all__ = ["SpconvSparseBackend", "import_spconv"]
