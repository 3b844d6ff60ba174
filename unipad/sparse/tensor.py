"""Sparse voxel tensor and kernel maps for the torch-native sparse convolution.

A ``SparseTensor`` holds the active sites of a batch of voxel grids: features [V, C] and
integer coordinates [V, 4] (b, z, y, x), with the grid's ``spatial_shape`` (Z, Y, X).
Every site has a linear int64 key ``((b * Z + z) * Y + y) * X + x``; kernel maps
(which input site feeds which output site through which kernel offset) are found by
looking keys up either in a dense index table (small grids) or with
``torch.searchsorted`` on the sorted keys (large grids). All ops are device-agnostic.

Kernel maps are cached in ``SparseTensor.cache`` under a layer's ``indice_key``; the
cache dict is the same object along a network, so a submanifold layer reuses the map of
an earlier layer with the same key and an inverse conv finds the sites and map of the
strided conv that shares its key (the spconv convention).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch

from unipad.geometry import Voxels

# Grids with at most this many cells (B * Z * Y * X) use a dense key -> row table
# (int64, 8 bytes per cell, transient); larger grids use searchsorted on the sorted keys.
# Measured on this CPU: the table wins below ~4M cells, searchsorted above (filling the
# table costs more than the binary searches).
DENSE_TABLE_MAX_CELLS = 1 << 22


def triple(value: int | Sequence[int], name: str) -> tuple[int, int, int]:
    """Expand an int or a 3-sequence (z, y, x) to a tuple of three ints."""
    if isinstance(value, int):
        return (value, value, value)
    value = tuple(int(v) for v in value)
    if len(value) != 3:
        raise ValueError(f"{name}={list(value)}: expected an int or 3 ints (z, y, x)")
    return value


def linear_keys(coords: torch.Tensor, spatial_shape: Sequence[int]) -> torch.Tensor:
    """Linear int64 keys [V] of coords [V, 4] (b, z, y, x) in a grid of ``spatial_shape`` (Z, Y, X)."""
    Z, Y, X = spatial_shape
    return ((coords[:, 0] * Z + coords[:, 1]) * Y + coords[:, 2]) * X + coords[:, 3]


def keys_to_coords(keys: torch.Tensor, spatial_shape: Sequence[int]) -> torch.Tensor:
    """Inverse of ``linear_keys``: keys [V] -> coords [V, 4] long (b, z, y, x)."""
    Z, Y, X = spatial_shape
    x = keys % X
    rest = keys // X
    y = rest % Y
    rest = rest // Y
    z = rest % Z
    b = rest // Z
    return torch.stack([b, z, y, x], dim=1)


class KeyIndex:
    """Lookup from linear keys to row indices of a site set.

    Args:
        keys: [V] int64 linear keys of the sites (any order, no duplicates).
        num_cells: B * Z * Y * X, the size of the key space.

    Raises:
        ValueError: if two sites share a key.
    """

    def __init__(self, keys: torch.Tensor, num_cells: int):
        self.num_cells = num_cells
        self.num_sites = keys.numel()
        if num_cells <= DENSE_TABLE_MAX_CELLS:
            self.table = torch.full((num_cells,), -1, dtype=torch.long, device=keys.device)
            rows = torch.arange(keys.numel(), device=keys.device)
            self.table[keys] = rows
            # a duplicated key keeps only one of its rows in the table
            if keys.numel() and not bool((self.table[keys] == rows).all()):
                raise ValueError("coords: duplicate sites (two rows share the same (b, z, y, x))")
            self.sorted_keys = self.order = None
        else:
            self.table = None
            if keys.numel() > 1 and bool((keys[1:] > keys[:-1]).all()):
                self.sorted_keys, self.order = keys, None  # already sorted (voxelize output)
            else:
                self.sorted_keys, self.order = torch.sort(keys)
            if keys.numel() > 1 and not bool((self.sorted_keys[1:] > self.sorted_keys[:-1]).all()):
                raise ValueError("coords: duplicate sites (two rows share the same (b, z, y, x))")

    def find(self, query: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Rows [...] of query keys [...] in [0, num_cells) (-1 where absent or ``valid`` [...] is False)."""
        if valid is not None:
            query = torch.where(valid, query, torch.zeros_like(query))
        if self.table is not None:
            rows = self.table[query]
        elif self.num_sites == 0:
            return torch.full_like(query, -1)
        else:
            pos = torch.searchsorted(self.sorted_keys, query).clamp_max_(self.num_sites - 1)
            hit = self.sorted_keys[pos] == query
            rows = pos if self.order is None else self.order[pos]
            rows = torch.where(hit, rows, torch.full_like(rows, -1))
        return rows if valid is None else torch.where(valid, rows, torch.full_like(rows, -1))


def unique_keys(keys: torch.Tensor, num_cells: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Sorted unique keys [U] and the inverse [N] (row of each key in the unique set)."""
    if num_cells <= DENSE_TABLE_MAX_CELLS:
        mark = torch.zeros(num_cells, dtype=torch.bool, device=keys.device)
        mark[keys] = True
        uniq = mark.nonzero().squeeze(1)
        table = torch.empty(num_cells, dtype=torch.long, device=keys.device)
        table[uniq] = torch.arange(uniq.numel(), device=keys.device)
        return uniq, table[keys]
    return torch.unique(keys, sorted=True, return_inverse=True)


class _ScatterDense(torch.autograd.Function):
    """features [U, C] at linear keys [U] -> dense [B, C, Z*Y*X], written channels-first directly."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, keys: torch.Tensor, batch_size: int, cells: int) -> torch.Tensor:
        out = features.new_zeros(batch_size, features.shape[1], cells)
        out.permute(0, 2, 1).index_put_((keys // cells, keys % cells), features)
        ctx.save_for_backward(keys)
        ctx.dims = (batch_size, features.shape[1], cells)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (keys,) = ctx.saved_tensors
        B, C, cells = ctx.dims
        # [C, B * cells] rows: one contiguous gather per channel (a view when B == 1)
        g = grad.reshape(B, C, cells).transpose(0, 1).reshape(C, B * cells)
        return g.index_select(1, keys).t(), None, None, None


def scatter_to_dense(
    features: torch.Tensor, keys: torch.Tensor, batch_size: int, spatial_shape: Sequence[int]
) -> torch.Tensor:
    """Dense [B, C, Z, Y, X] with ``features`` [U, C] at unique linear ``keys`` [U], zeros elsewhere.

    Differentiable in ``features``.
    """
    Z, Y, X = spatial_shape
    return _ScatterDense.apply(features, keys, int(batch_size), Z * Y * X).view(batch_size, -1, Z, Y, X)


@dataclass
class KernelMap:
    """Gather -> matmul -> scatter plan of one sparse convolution.

    Pairs are grouped by kernel offset: for offset k, pairs ``bounds[k]:bounds[k+1]``
    compute ``out[dst] += in[src] @ W_k``. The identity offset of a submanifold conv
    (centre tap, every site to itself) is not stored as pairs but applied as one matmul.

    Attributes:
        src: [N] long rows of the conv input.
        dst: [N] long rows of the conv output.
        bounds: K + 1 python ints, segment boundaries of the kernel offsets in src/dst.
        num_out: number of output sites.
        identity_offset: flat index of the centre tap handled densely, or None.
    """

    src: torch.Tensor
    dst: torch.Tensor
    bounds: tuple[int, ...]
    num_out: int
    identity_offset: int | None = None

    @property
    def num_pairs(self) -> int:
        return int(self.src.numel()) + (self.num_out if self.identity_offset is not None else 0)

    def transposed(self, num_out: int) -> KernelMap:
        """The map of the inverse conv: every pair read backwards (identity offset unsupported)."""
        if self.identity_offset is not None:
            raise ValueError("KernelMap.transposed: a submanifold map has no inverse conv")
        return KernelMap(self.dst, self.src, self.bounds, num_out, None)


@dataclass
class SubMIndices:
    """Cached map of a submanifold conv: the site set it was built on and its parameters."""

    coords: torch.Tensor
    kernel_size: tuple[int, int, int]
    dilation: tuple[int, int, int]
    kmap: KernelMap


@dataclass
class ConvIndices:
    """Cached map of a strided/regular sparse conv (its inverse conv restores ``in_coords``)."""

    in_coords: torch.Tensor
    in_shape: tuple[int, int, int]
    out_coords: torch.Tensor
    out_shape: tuple[int, int, int]
    kernel_size: tuple[int, int, int]
    stride: tuple[int, int, int]
    padding: tuple[int, int, int]
    dilation: tuple[int, int, int]
    kmap: KernelMap


@dataclass
class SparseTensor:
    """Active sites of a batch of voxel grids.

    Attributes:
        features: [V, C] float features of the sites.
        coords: [V, 4] long (b, z, y, x) integer coordinates, unique rows.
        spatial_shape: (Z, Y, X) grid size.
        batch_size: B (frames may have no sites).
        cache: indice_key -> SubMIndices / ConvIndices, the same dict object along a network.
    """

    features: torch.Tensor
    coords: torch.Tensor
    spatial_shape: tuple[int, int, int]
    batch_size: int
    cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.spatial_shape = tuple(int(s) for s in self.spatial_shape)
        if len(self.spatial_shape) != 3 or min(self.spatial_shape) <= 0:
            raise ValueError(f"spatial_shape={list(self.spatial_shape)}: expected 3 positive ints (Z, Y, X)")
        if self.features.dim() != 2:
            raise ValueError(f"features: expected [V, C], got shape {tuple(self.features.shape)}")
        if self.coords.dim() != 2 or self.coords.shape[1] != 4 or self.coords.dtype != torch.long:
            raise ValueError(
                f"coords: expected [V, 4] long (b, z, y, x), got {tuple(self.coords.shape)} {self.coords.dtype}"
            )
        if self.coords.shape[0] != self.features.shape[0]:
            raise ValueError(
                f"coords/features: row counts differ ({self.coords.shape[0]} vs {self.features.shape[0]})"
            )

    @classmethod
    def from_voxels(cls, voxels: Voxels) -> SparseTensor:
        """Wrap ``unipad.geometry.Voxels`` (features [V, F], coords [V, 4] long) without copying."""
        return cls(voxels.features, voxels.coords.long(), tuple(voxels.spatial_shape), int(voxels.batch_size))

    @property
    def num_sites(self) -> int:
        return int(self.coords.shape[0])

    @property
    def num_cells(self) -> int:
        Z, Y, X = self.spatial_shape
        return self.batch_size * Z * Y * X

    @property
    def device(self) -> torch.device:
        return self.features.device

    def keys(self) -> torch.Tensor:
        """Linear int64 keys [V] of the sites."""
        return linear_keys(self.coords, self.spatial_shape)

    def replace_features(self, features: torch.Tensor) -> SparseTensor:
        """Same sites (and shared cache) with new features [V, C']."""
        return SparseTensor(features, self.coords, self.spatial_shape, self.batch_size, self.cache)

    def to_dense(self) -> torch.Tensor:
        """Dense volume [B, C, Z, Y, X] (zeros at inactive sites); differentiable in the features."""
        return scatter_to_dense(self.features, self.keys(), self.batch_size, self.spatial_shape)
