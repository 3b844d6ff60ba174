"""Sparse backend selection: "auto", "torch" or "spconv".

``get_sparse_backend(name)`` returns a layer factory with one small API (subm / conv / inverse /
sequential builders and from_voxels / features / coords / spatial_shape / replace_features /
to_dense accessors), so a model is written once against it: ``TorchSparseBackend``
(``unipad.sparse.torch_backend``, CPU and CUDA) or ``SpconvSparseBackend``
(``unipad.sparse.spconv_backend``, CUDA only). "auto" picks spconv only when CUDA is available
and ``spconv.pytorch`` imports, otherwise the torch-native backend.
"""
from __future__ import annotations

import torch

from unipad.sparse.spconv_backend import SpconvSparseBackend, import_spconv
from unipad.sparse.torch_backend import TorchSparseBackend

BACKENDS = ("auto", "torch", "spconv")


def resolve_backend(backend: str = "auto") -> str:
    """Name of the backend to use: "torch" or "spconv".

    Raises:
        ValueError: unknown name, or "spconv" requested without CUDA or without spconv.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {list(BACKENDS)}")
    if backend == "torch":
        return "torch"
    cuda = torch.cuda.is_available()
    if backend == "auto":
        return "spconv" if cuda and import_spconv() is not None else "torch"
    if not cuda:
        raise ValueError("backend='spconv': needs CUDA (spconv's CPU path is unfit for training); use 'torch'/'auto'")
    if import_spconv() is None:
        raise ValueError("backend='spconv': spconv.pytorch is not importable (pip install 'unipad[cuda]'); use 'auto'")
    return "spconv"


def get_sparse_backend(backend: str = "auto") -> TorchSparseBackend | SpconvSparseBackend:
    """The layer factory for ``backend`` ("auto", "torch" or "spconv"; see ``resolve_backend``)."""
    return SpconvSparseBackend() if resolve_backend(backend) == "spconv" else TorchSparseBackend()


__all__ = ["BACKENDS", "resolve_backend", "get_sparse_backend"]
