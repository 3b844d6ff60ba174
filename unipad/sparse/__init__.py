"""Sparse 3D convolution: torch-native backend (CPU/CUDA reference) and an spconv (CUDA) backend."""
from unipad.sparse.backend import get_sparse_backend, resolve_backend
from unipad.sparse.conv import SparseConv3d, SparseInverseConv3d, SparseModule, SparseSequential, SubMConv3d
from unipad.sparse.spconv_backend import SpconvSparseBackend
from unipad.sparse.tensor import SparseTensor
from unipad.sparse.torch_backend import TorchSparseBackend

__all__ = [
    "SparseConv3d",
    "SparseInverseConv3d",
    "SparseModule",
    "SparseSequential",
    "SparseTensor",
    "SpconvSparseBackend",
    "SubMConv3d",
    "TorchSparseBackend",
    "get_sparse_backend",
    "resolve_backend",
]
