"""Compiled CPU kernels of the trilinear lookup (``trilinear_kernels.c``): corner gather (blend), corner
weights, volume-gradient splat, and the corners of ``grid_sample``'s border mode.

Built on first use by the build cache (:mod:`unipad.ops.build_cache`). Calls go through ctypes, which
releases the GIL, so the work is split over ``torch.get_num_threads()`` worker threads
(:mod:`unipad.ops.workers`): rows for the blend and the corner weights, channels for the splat (no two
threads write one cell). References: the torch kernels of :mod:`unipad.ops.trilinear` (embedding_bag
gathers) and ``index_add`` (tests/unit/ops/test_native.py).

Where no compiler is found or the build fails, :func:`available` is False after one warning and
the lookup uses its pure-torch kernels (the same values up to summation order).
``UNIPAD_NATIVE=0`` disables the kernels. CPU tensors of float32 / float64 only.
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from unipad.ops.build_cache import DTYPE_SUFFIX as _SUFFIX
from unipad.ops.build_cache import LazyLibrary, load_library
from unipad.ops.workers import map_on_workers

__all__ = ["available", "blend", "border_corners", "corner_weights", "splat", "usable"]

SOURCE = Path(__file__).with_name("trilinear_kernels.c")


def _load() -> ctypes.CDLL:
    lib = load_library(SOURCE)
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    for sfx in _SUFFIX.values():
        getattr(lib, "blend" + sfx).argtypes = [p, p, p, p, i64, i64, i64, i64]
        getattr(lib, "splat" + sfx).argtypes = [p, p, p, p, i64, i64, i64, i64, i64]
        getattr(lib, "weights" + sfx).argtypes = [p, p, p, p, i64, i64, i64]
        getattr(lib, "border_corners" + sfx).argtypes = [p, p, p, i64, i64, i64, i64, i64]
    return lib


_LIB = LazyLibrary(_load, "compiled trilinear kernels (the torch kernels instead)")
available = _LIB.available
usable = _LIB.usable


def _kernel(name: str, dtype: torch.dtype):
    if not available():
        raise RuntimeError("unipad.ops.native: the compiled kernels are not available (see the log warning)")
    return getattr(_LIB.lib, name + _SUFFIX[dtype])


def _run(fn, ranges: list[tuple[int, int]]) -> None:
    """fn(lo, hi) for every non-empty range, one range per worker thread."""
    map_on_workers(lambda r: fn(*r), [r for r in ranges if r[1] > r[0]])


def _split(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    step = -(-n // max(parts, 1))
    step = -(-step // align) * align
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)] if n else []


def blend(table: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """out[p, g] = sum_k weights[p, g, k] * table[idx[p, k]]: table [R, C], idx [N, 8] int64,
    weights [N, G, 8] -> [N, G, C]."""
    n, g, _ = weights.shape
    c = table.shape[1]
    table, idx, weights = table.contiguous(), idx.contiguous(), weights.contiguous()
    out = table.new_empty(n, g, c)
    fn = _kernel("blend", table.dtype)
    args = (out.data_ptr(), table.data_ptr(), idx.data_ptr(), weights.data_ptr())
    _run(lambda lo, hi: fn(*args, lo, hi, g, c), _split(n, torch.get_num_threads(), 64))
    return out


def splat(n_rows: int, idx: torch.Tensor, sources: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """grad[idx[p, k]] += sum_s w_s[p, k] * v_s[p] for sources (v_s [N, C], w_s [N, 8]) -> [n_rows, C]."""
    vals = [v.contiguous() for v, _ in sources]
    wts = [w.to(vals[0].dtype).contiguous() for _, w in sources]
    n, c = vals[0].shape
    idx = idx.contiguous()
    grad = vals[0].new_zeros(n_rows, c)
    vp = (ctypes.c_void_p * len(vals))(*[v.data_ptr() for v in vals])
    wp = (ctypes.c_void_p * len(wts))(*[w.data_ptr() for w in wts])
    fn = _kernel("splat", grad.dtype)
    # channel blocks of 16 floats / 8 doubles: one 64-byte cache line per thread and table row
    align = 64 // grad.element_size()
    _run(lambda lo, hi: fn(grad.data_ptr(), idx.data_ptr(), vp, wp, len(vals), n, c, lo, hi),
         _split(c, torch.get_num_threads(), align))
    return grad


def corner_weights(ax: torch.Tensor, dax: torch.Tensor, selections: tuple[int, ...]) -> torch.Tensor:
    """Products of per-axis corner weights: ax, dax [N, 3, 2] (weights, derivatives) -> [N, G, 8] with
    out[p, g, 4 dz + 2 dy + dx] = z * y * x, axis a's factor from dax where bit a of selections[g] is set."""
    n = ax.shape[0]
    ax, dax = ax.contiguous(), dax.contiguous()
    sel = torch.tensor(selections, dtype=torch.int64)
    out = ax.new_empty(n, len(selections), 8)
    fn = _kernel("weights", ax.dtype)
    args = (out.data_ptr(), ax.data_ptr(), dax.data_ptr(), sel.data_ptr(), len(selections))
    _run(lambda lo, hi: fn(*args, lo, hi), _split(n, torch.get_num_threads(), 64))
    return out


def border_corners(grid: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Corners of ``grid_sample(bilinear, border, align_corners=False)`` on [N, h, w] maps for grid [N, M, 2]
    (normalised x, y): (idx [N * M, 8] int64 rows of the [N * h * w] channels-last table, weights [N * M, 8];
    nw, ne, sw, se, then four zero-weight pads), as :func:`splat` takes them."""
    n, m, _ = grid.shape
    grid = grid.contiguous()
    idx = torch.empty(n * m, 8, dtype=torch.int64)
    wts = grid.new_empty(n * m, 8)
    fn = _kernel("border_corners", grid.dtype)
    args = (idx.data_ptr(), wts.data_ptr(), grid.data_ptr(), m, h, w)
    _run(lambda lo, hi: fn(*args, lo, hi), _split(n * m, torch.get_num_threads(), 64))
    return idx, wts
