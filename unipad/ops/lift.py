"""The camera lift's voxel pooling (LSS "splat"): softmax depth x context summed into voxels, without the outer
product, and the frustum points' voxel rows.

The lift puts, at every frustum point p = (camera, depth bin d, feature cell), the feature prob[p] * ctx[cell]
and sums the points of each voxel: out[idx[p]] += prob[p] * ctx[cell] (idx[p] = -1: outside the grid, dropped).

- :func:`splat_reference`: the plain-torch path (the outer product [BN, D, HW, C] and ``index_add``), autograd.
- :func:`splat`: the same sums; on CPU float32 / float64 with the compiled kernels (``lift_kernels.c``) an
  autograd Function whose forward scatters prob x ctx rows straight into the volume and whose backward
  gathers, per point, the volume gradient row once for both gradients. The forward's values are those of the
  reference bit for bit (products rounded, then added in the reference's order); the backward's up to
  summation order. Elsewhere (CUDA, bf16, no compiler, ``UNIPAD_NATIVE=0``) a torch Function that forms the
  outer product one chunk of ``CHUNK_ELEMENTS`` at a time and keeps none of it for the backward (the paper
  preset's whole product is 17 GB); the same values (on CPU the forward bit for bit).
- :func:`voxel_index` / :func:`voxel_index_reference`: linear voxel rows of points, the same integers
  (the kernel repeats ``VolumeGrid.voxel_coords``' float operations).

Tests: tests/unit/ops/test_lift.py (float64 equality with the references, forward and gradients).
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import torch
from torch.autograd.function import once_differentiable

from unipad.geometry import VolumeGrid
from unipad.ops.build_cache import DTYPE_SUFFIX as _SUFFIX
from unipad.ops.build_cache import LazyLibrary, load_library
from unipad.ops.workers import map_on_workers

__all__ = ["available", "pool_rows", "splat", "splat_reference", "usable", "voxel_index", "voxel_index_reference"]

SOURCE = Path(__file__).with_name("lift_kernels.c")
FLAGS = ("-ffp-contract=off",)  # no fused multiply-add: the forward rounds prob * ctx as torch does


def _load() -> ctypes.CDLL:
    lib = load_library(SOURCE, FLAGS)
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    for sfx in _SUFFIX.values():
        getattr(lib, "lift_fwd" + sfx).argtypes = [p, p, p, p] + [i64] * 6
        getattr(lib, "lift_bwd" + sfx).argtypes = [p] * 6 + [i64] * 5
        getattr(lib, "voxel_index" + sfx).argtypes = [p, p, i64, i64, i64, p, p, i64, i64, i64, i64, i64]
    return lib


_LIB = LazyLibrary(_load, "compiled lift kernels (the torch lift instead)")
available = _LIB.available
usable = _LIB.usable


def _ranges(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    """[0, n) in at most ``parts`` ranges whose starts are multiples of ``align``."""
    step = -(-max(-(-n // max(parts, 1)), 1) // align) * align
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)]


def _run(fn, ranges: list[tuple[int, int]]) -> None:
    map_on_workers(lambda r: fn(*r), ranges)


# ----------------------------------------------------------------------------- voxel rows


def voxel_index_reference(points: torch.Tensor, grid: VolumeGrid) -> torch.Tensor:
    """Voxel rows of points: points [B, P, 3] (LiDAR frame, metres) -> [B, P] int64 rows of the [B * Z * Y * X]
    flattened volume, ((b * Z + iz) * Y + iy) * X + ix, or -1 outside the grid."""
    Z, Y, X = grid.shape_zyx
    zyx, inside = grid.voxel_coords(points)  # [B, P, 3], [B, P]
    b = torch.arange(points.shape[0], device=points.device)[:, None]
    lin = ((b * Z + zyx[..., 0]) * Y + zyx[..., 1]) * X + zyx[..., 2]
    return torch.where(inside, lin, torch.full_like(lin, -1))


def voxel_index(points: torch.Tensor, grid: VolumeGrid) -> torch.Tensor:
    """:func:`voxel_index_reference` (the same integers), in C on CPU float32 / float64 points; the point rows
    may be strided (e.g. the x, y, z of homogeneous [B, P, 4] points)."""
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"voxel_index: expected points [B, P, 3], got {list(points.shape)}")
    if not usable(points) or points.stride(-1) != 1:
        return voxel_index_reference(points, grid)
    B, P, _ = points.shape
    Z, Y, X = grid.shape_zyx
    lo = torch.tensor(grid.pc_range[:3], dtype=points.dtype)
    size = torch.tensor(grid.voxel_size, dtype=points.dtype)
    lin = torch.empty(B, P, dtype=torch.int64)
    fn = getattr(_LIB.lib, "voxel_index" + _SUFFIX[points.dtype])
    args = (lin.data_ptr(), points.data_ptr(), P, points.stride(0), points.stride(1), lo.data_ptr(),
            size.data_ptr(), X, Y, Z)
    _run(lambda r0, r1: fn(*args, r0, r1), _ranges(B * P, torch.get_num_threads(), 4096))
    return lin


# ----------------------------------------------------------------------------- the splat


def pool_rows(index: torch.Tensor, rows: torch.Tensor, n_cells: int) -> torch.Tensor:
    """Sum rows [P, C] into [n_cells, C] at index [P] (int64; -1 = dropped) with ``index_add``."""
    return rows.new_zeros(n_cells, rows.shape[1]).index_add_(0, *_kept(index, rows))


def splat_reference(prob: torch.Tensor, ctx: torch.Tensor, index: torch.Tensor, n_cells: int) -> torch.Tensor:
    """out[index[p]] += prob[p] * ctx[cell(p)] through the outer product (autograd).

    Args:
        prob: [BN, D, HW] depth probabilities of the frustum points (camera-major, then bin, then cell).
        ctx: [BN, C, HW] context of the feature cells.
        index: [BN, D, HW] int64 voxel rows, -1 outside.
        n_cells: rows of the pooled volume.

    Returns:
        [n_cells, C] channels-last sums.
    """
    lifted = (prob[:, :, None] * ctx[:, None]).permute(0, 1, 3, 2)  # [BN, D, HW, C]
    return pool_rows(index.reshape(-1), lifted.reshape(-1, ctx.shape[1]), n_cells)


class _SplatFn(torch.autograd.Function):
    """:func:`splat_reference` in two C kernels; ctx travels channels last [BN, HW, C]."""

    @staticmethod
    def forward(fctx, prob, ctx, index, n_cells):
        BN, D, HW = prob.shape
        C = ctx.shape[1]
        prob, index = prob.contiguous(), index.contiguous()
        ctx_cl = ctx.permute(0, 2, 1).contiguous()  # [BN, HW, C]
        out = prob.new_zeros(n_cells, C)
        fn = getattr(_LIB.lib, "lift_fwd" + _SUFFIX[prob.dtype])
        args = (out.data_ptr(), prob.data_ptr(), ctx_cl.data_ptr(), index.data_ptr(), BN, D, HW, C)
        # channel blocks of one 64-byte cache line per thread and volume row
        _run(lambda c0, c1: fn(*args, c0, c1), _ranges(C, torch.get_num_threads(), 64 // out.element_size()))
        fctx.save_for_backward(prob, ctx_cl, index)
        return out

    @staticmethod
    @once_differentiable
    def backward(fctx, gout):
        prob, ctx_cl, index = fctx.saved_tensors
        BN, D, HW = prob.shape
        C = ctx_cl.shape[2]
        gout = gout.to(prob.dtype).contiguous()
        gprob = torch.empty_like(prob)
        gctx = torch.empty_like(ctx_cl)
        fn = getattr(_LIB.lib, "lift_bwd" + _SUFFIX[prob.dtype])
        args = (gprob.data_ptr(), gctx.data_ptr(), gout.data_ptr(), prob.data_ptr(), ctx_cl.data_ptr(),
                index.data_ptr(), D, HW, C)
        _run(lambda b0, b1: fn(*args, b0, b1), _ranges(BN, torch.get_num_threads()))
        return gprob, gctx.permute(0, 2, 1), None, None


CHUNK_ELEMENTS = 1 << 23  # outer-product elements per chunk of the torch path (32 MiB of float32)


class _ChunkedSplatFn(torch.autograd.Function):
    """:func:`splat_reference` in torch, over chunks of (camera, bin) rows: the outer product exists one chunk at a
    time and is not kept for the backward, which gathers the volume gradient per chunk (any device and dtype)."""

    @staticmethod
    def forward(fctx, prob, ctx, index, n_cells):
        BN, D, HW = prob.shape
        C = ctx.shape[1]
        ctx_cl = ctx.permute(0, 2, 1)  # [BN, HW, C] (a view)
        p2, i2 = prob.reshape(BN * D, HW), index.reshape(BN * D, HW)
        out = torch.zeros(n_cells, C, dtype=torch.result_type(prob, ctx), device=prob.device)
        for r0, r1 in _ranges(BN * D, -(-BN * D * HW * C // CHUNK_ELEMENTS)):
            cam = torch.arange(r0, r1, device=prob.device) // D
            rows = p2[r0:r1, :, None] * ctx_cl[cam]  # [rows, HW, C], points in the reference's order
            out = out.index_add_(0, *_kept(i2[r0:r1].reshape(-1), rows.reshape(-1, C)))
        fctx.save_for_backward(prob, ctx, index)
        return out

    @staticmethod
    @once_differentiable
    def backward(fctx, gout):
        prob, ctx, index = fctx.saved_tensors
        BN, D, HW = prob.shape
        C = ctx.shape[1]
        ctx_cl = ctx.permute(0, 2, 1)
        p2, i2 = prob.reshape(BN * D, HW), index.reshape(BN * D, HW)
        gout = gout.to(torch.result_type(prob, ctx))
        gprob = torch.empty_like(p2)
        gctx = ctx.new_zeros(BN, HW, C)
        for r0, r1 in _ranges(BN * D, -(-BN * D * HW * C // CHUNK_ELEMENTS)):
            cam = torch.arange(r0, r1, device=prob.device) // D
            idx = i2[r0:r1]
            g = gout[idx.clamp_min(0)].masked_fill_((idx < 0)[..., None], 0)  # [rows, HW, C]; 0 outside
            gprob[r0:r1] = (g * ctx_cl[cam]).sum(-1)
            gctx.index_add_(0, cam, (p2[r0:r1, :, None] * g).to(ctx.dtype))
        return gprob.view(BN, D, HW), gctx.permute(0, 2, 1), None, None


def _kept(index: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    keep = index >= 0
    return index[keep], rows[keep]


def splat(prob: torch.Tensor, ctx: torch.Tensor, index: torch.Tensor, n_cells: int) -> torch.Tensor:
    """:func:`splat_reference` (same arguments and result) without the whole outer product: the C kernels on CPU
    (prob and ctx of one dtype, float32 or float64; bf16 / fp16 inputs computed in float32, a float32 result), else
    the chunked torch path (CUDA, no compiler)."""
    if prob.dim() != 3 or ctx.dim() != 3 or index.shape != prob.shape or ctx.shape[::2] != prob.shape[::2]:
        raise ValueError(
            f"lift.splat: expected prob [BN, D, HW], ctx [BN, C, HW] and index [BN, D, HW], got "
            f"{list(prob.shape)}, {list(ctx.shape)} and {list(index.shape)}"
        )
    up = torch.promote_types(torch.promote_types(prob.dtype, ctx.dtype), torch.float32)
    if {prob.dtype, ctx.dtype} & {torch.bfloat16, torch.float16} and usable(prob.new_empty(0, dtype=up)):
        # bf16 autocast on CPU: the kernels in float32 (the torch path's bf16 products, gathers and index_add_ are
        # several times slower there: docs/benchmarks.md, "bf16 mixed precision on CPU"); a float32 volume
        prob, ctx = prob.to(up), ctx.to(up)
    if prob.dtype == ctx.dtype and usable(prob, ctx):
        return _SplatFn.apply(prob, ctx, index, n_cells)
    return _ChunkedSplatFn.apply(prob, ctx, index, n_cells)
