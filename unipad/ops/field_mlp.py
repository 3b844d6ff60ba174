"""Compiled CPU kernel of the SDF field's whole MLP head (forward and backward), ``field_mlp_kernels.c``.

Built on first use like the trilinear kernels (:func:`unipad.ops.build_cache.load_library`: system C
compiler, ``-march=native`` then without, per-user cache, atomic), called through ctypes with the rows
split over ``torch.get_num_threads()`` worker threads. :func:`available` is False after one warning
where it cannot be built (or ``UNIPAD_NATIVE=0``); :class:`unipad.ops.fused_mlp.FusedFieldFn` then
runs its blocked torch kernels (the same values up to rounding). CPU float32 / float64 only.

The kernel's math is FusedFieldFn's (see there); its backward recomputes the forward per block of 64
rows instead of saving activations, so the forward saves only its inputs.
"""
from __future__ import annotations

import ctypes
import logging
from pathlib import Path

import torch

from unipad.ops.build_cache import DTYPE_SUFFIX as _SUFFIX
from unipad.ops.build_cache import LazyLibrary, load_library
from unipad.ops.workers import map_on_workers

__all__ = ["available", "backward", "forward", "usable"]

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("field_mlp_kernels.c")
BLOCK = 64  # rows per kernel block (BR in the C file); thread ranges are multiples of it


def _load() -> ctypes.CDLL:
    # -fno-trapping-math lets the compiler if-convert the selects around divisions (values unchanged);
    # -ffp-contract=fast: FMAs (ISO -std=c99 turns contraction off)
    lib = load_library(SOURCE, ("-fno-trapping-math", "-ffp-contract=fast"))
    p, i64, dbl = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    for sfx in _SUFFIX.values():
        fwd = getattr(lib, "field_mlp_forward" + sfx)
        fwd.argtypes = [p, dbl, dbl] + [p] * 8 + [i64, i64]
        fwd.restype = ctypes.c_int
        bwd = getattr(lib, "field_mlp_backward" + sfx)
        bwd.argtypes = [p, dbl, dbl] + [p] * 13 + [i64, i64]
        bwd.restype = ctypes.c_int
    return lib


_LIB = LazyLibrary(_load, "compiled field MLP kernel (the torch kernels instead)")
available = _LIB.available
usable = _LIB.usable


def _ptr(t: torch.Tensor | None):
    return None if t is None else t.data_ptr()


def _ranges(n: int) -> list[tuple[int, int]]:
    parts = max(1, torch.get_num_threads())
    step = -(-n // parts)
    step = -(-step // BLOCK) * BLOCK
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)] if n else []


def _dims(cfg, C: int, U: int, P: int) -> ctypes.Array:
    W, O, nh, _beta, normals, rgb, Wr, nr, _scale = cfg
    return (ctypes.c_int64 * 10)(C, W, O, nh, Wr, nr, U, int(rgb), int(normals), P)


def _check(codes: list[int]) -> None:
    if any(codes):
        raise MemoryError("field MLP kernel: scratch allocation failed")


def forward(cfg, prm: torch.Tensor, f: torch.Tensor, x: torch.Tensor, jac: torch.Tensor | None,
            dirs: torch.Tensor | None, U: int):
    """Head forward. prm: concatenated parameters (FusedFieldFn order); f [N, C], x [N, 3],
    jac [N, 3, C] (normals), dirs [N, 3] (rgb) -> (out [N, O], normal [N, 3] | None, rgb [N, 3] | None)."""
    n, C = f.shape
    out = f.new_empty(n, cfg.sdf_out)
    normal = f.new_empty(n, 3) if cfg.normals else None
    rgb = f.new_empty(n, 3) if cfg.rgb else None
    fn = getattr(_LIB.lib, "field_mlp_forward" + _SUFFIX[f.dtype])
    dims = _dims(cfg, C, U, prm.numel())
    args = (dims, cfg.beta, 1.0 / cfg.scale, _ptr(prm), _ptr(f), _ptr(x), _ptr(jac), _ptr(dirs),
            _ptr(out), _ptr(normal), _ptr(rgb))
    _check(map_on_workers(lambda r: fn(*args, *r), _ranges(n)))
    return out, normal, rgb


def backward(cfg, prm, f, x, jac, dirs, U: int, g_sdf, g_n, g_rgb, dw: torch.Tensor | None):
    """Head backward (recomputes the forward). g_sdf [N], g_n [N, 3], g_rgb [N, 3] may be None;
    dw [N, 3, 8] (corner-weight derivatives) asks for the normal's volume-gradient source.

    Returns (grad_f [N, C], d prm [P], g [N, C] | None, u [N, 8] | None): the splat source (g, u).
    """
    n, C = f.shape
    grad_f = f.new_empty(n, C)
    g_out = f.new_empty(n, C) if dw is not None else None
    u_out = f.new_empty(n, 8) if dw is not None else None
    ranges = _ranges(n)
    dprm = prm.new_zeros(max(len(ranges), 1), prm.numel())
    fn = getattr(_LIB.lib, "field_mlp_backward" + _SUFFIX[f.dtype])
    dims = _dims(cfg, C, U, prm.numel())
    args = (dims, cfg.beta, 1.0 / cfg.scale, _ptr(prm), _ptr(f), _ptr(x), _ptr(jac), _ptr(dirs),
            _ptr(g_sdf), _ptr(g_n), _ptr(g_rgb), _ptr(dw), _ptr(grad_f), _ptr(g_out), _ptr(u_out))
    _check(map_on_workers(lambda ir: fn(*args, dprm[ir[0]].data_ptr(), *ir[1]), list(enumerate(ranges))))
    return grad_f, dprm.sum(0), g_out, u_out
