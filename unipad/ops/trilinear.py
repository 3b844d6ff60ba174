"""Trilinear lookup of a dense feature volume at metric points (zero padding outside the grid).

Convention: voxel centres sit at integer indices (``VolumeGrid.to_index``); a point takes the
trilinear blend of its 8 surrounding voxel centres and corners outside the grid contribute 0,
so features fade linearly to zero over the half voxel beyond the outermost centres and are 0
further out. Volumes are [B, C, Z, Y, X], points [B, M, 3] (x, y, z) in metres, LiDAR frame.

Two implementations with identical values:

* **fast** (:func:`trilinear`, :class:`TrilinearLookup`): custom autograd Functions on a
  zero-padded channels-last copy of the volume. The corner gathers and the splat run in compiled
  C kernels (:mod:`unipad.ops.native`) where a C compiler is available; the torch kernels
  described next are the fallback. Values, the spatial Jacobian d f / d x and the
  contraction J^T g needed for analytic SDF normals all come from the same 8 corner indices and
  weights with ``F.embedding_bag`` (a fused gather-weighted-sum: no [N, 8, C] intermediate).
  The volume gradient is a "splat" done as two fused gathers instead of a scatter (torch's CPU
  index_add / index_put / scatter_add measured 3-8x slower here): points are grouped by their
  base voxel, per-base corner sums are taken with one ``embedding_bag`` over the grouped points,
  and every voxel then gathers its (at most 8) per-base sums with a second one. Callers that
  process the points in base-voxel order anyway (the SDF field does: better cache locality)
  build the lookup with ``sort=True`` and the splat needs no sort of its own.
  When the normal contraction feeds on the values (the SDF field), its volume gradient is merged
  into the values' splat, so one splat serves both: the values' Function has two placeholder
  outputs, a *splat slot* (:class:`SplatSlot`), and the Function that consumes the slot returns its
  splat source (values [N, C], corner weights [N, 8]) as their gradient; autograd hands it to the
  values' backward, which runs after (the consumer takes the values as input). Backward passes are
  once-differentiable: normals never need a double backward because they are computed analytically.
* **reference** (:func:`trilinear_reference`): plain autograd gather-and-blend (like the official
  pure-PyTorch ``grid_sample_3d`` but with zero padding), differentiable to any order. Used for
  correctness tests and as the speed baseline.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from unipad.geometry import VolumeGrid
from unipad.ops import native

__all__ = [
    "Corners",
    "PaddedVolume",
    "SplatSlot",
    "TrilinearLookup",
    "ValuesFn",
    "trilinear",
    "trilinear_reference",
]


def _check_inputs(features: torch.Tensor, grid: VolumeGrid, points: torch.Tensor) -> None:
    if features.dim() != 5:
        raise ValueError(f"features: expected [B, C, Z, Y, X], got shape {tuple(features.shape)}")
    if tuple(features.shape[-3:]) != grid.shape_zyx:
        raise ValueError(
            f"features: spatial shape {tuple(features.shape[-3:])} does not match grid (Z, Y, X) = {grid.shape_zyx}"
        )
    if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] != features.shape[0]:
        raise ValueError(
            f"points: expected [B={features.shape[0]}, M, 3] metric xyz, got shape {tuple(points.shape)}"
        )


class PaddedVolume:
    """Zero-padded, channels-last copy of a volume: the table the fast lookup gathers from.

    ``table`` is [B * (Z+2) * (Y+2) * (X+2), C]; row ((b * Zp + z) * Yp + y) * Xp + x holds voxel
    (z-1, y-1, x-1) of frame b, and the one-voxel border is zero. It is built with ordinary
    (differentiable) torch ops, so gradients reach ``features``; build it once per volume and
    share it between lookups (the renderer queries the same volume twice per forward).

    Args:
        features: [B, C, Z, Y, X] volume on ``grid``.
        grid: the volume grid.
    """

    def __init__(self, features: torch.Tensor, grid: VolumeGrid):
        if features.dim() != 5 or tuple(features.shape[-3:]) != grid.shape_zyx:
            raise ValueError(
                f"features: expected [B, C, Z, Y, X] with (Z, Y, X) = {grid.shape_zyx}, got {tuple(features.shape)}"
            )
        b, c, z, y, x = features.shape
        self.grid = grid
        self.batch, self.channels = b, c
        self.dims_xyz = (x, y, z)
        self.padded_zyx = (z + 2, y + 2, x + 2)
        zp, yp, xp = self.padded_zyx
        self.rows_per_frame = zp * yp * xp
        self.table = _PadChannelsLastFn.apply(features)  # [B * Zp * Yp * Xp, C]
        # flat row offset of corner k = 4 dz + 2 dy + dx from the base corner
        self.corner_offsets = torch.tensor(
            [dz * yp * xp + dy * xp + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)],
            dtype=torch.long,
            device=features.device,
        )


class _PadChannelsLastFn(torch.autograd.Function):
    """[B, C, Z, Y, X] -> zero-padded channels-last rows [B * (Z+2) * (Y+2) * (X+2), C].

    Its backward writes the interior of the row gradient straight back in [B, C, Z, Y, X]
    layout (one strided copy instead of autograd's slice + permute + contiguous chain).
    """

    @staticmethod
    def forward(ctx, features):
        b, c, z, y, x = features.shape
        table = features.new_zeros(b, z + 2, y + 2, x + 2, c)
        table[:, 1:-1, 1:-1, 1:-1] = features.permute(0, 2, 3, 4, 1)
        ctx.shape = features.shape
        return table.view(-1, c)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        b, c, z, y, x = ctx.shape
        g = grad.view(b, z + 2, y + 2, x + 2, c)[:, 1:-1, 1:-1, 1:-1]
        return g.permute(0, 4, 1, 2, 3).contiguous()


def _axis_pairs(frac: torch.Tensor, inside: torch.Tensor, inv_size: torch.Tensor):
    """Per-axis weights [N, 3, 2] for corners (lower, upper) and their derivatives (metric)."""
    w = torch.stack([1.0 - frac, frac], dim=-1)
    sign = frac.new_tensor([-1.0, 1.0])
    dw = (inside.to(frac.dtype) * inv_size)[..., None] * sign  # zero where the coordinate was clamped
    return w, dw


def _outer3(ax: torch.Tensor, ay: torch.Tensor, az: torch.Tensor) -> torch.Tensor:
    """[N, 2] x 3 -> [N, 8] products in corner order k = 4 dz + 2 dy + dx."""
    return (az[:, :, None, None] * ay[:, None, :, None] * ax[:, None, None, :]).reshape(-1, 8)


# corner-weight sets of Corners.weights: bit a set = the derivative along axis a (x = 1, y = 2, z = 4)
WEIGHTS = (0,)
D_WEIGHTS = (1, 2, 4)
MIXED_D_WEIGHTS = (3, 5, 6)  # (x, y), (x, z), (y, z)


class Corners:
    """Corner indices and weights of N points on a :class:`PaddedVolume` (no autograd inside).

    Also carries lazily built pieces shared between the Functions of one lookup: the Jacobian and
    the sort of base voxels used by the splat (caches of values that depend on the points only).
    """

    def __init__(self, volume: PaddedVolume, points: torch.Tensor, sort: bool = False):
        grid = volume.grid
        b, m, _ = points.shape
        dtype, device = points.dtype, points.device
        pts = points.detach().reshape(-1, 3)
        dims = torch.tensor(volume.dims_xyz, dtype=dtype, device=device)
        # padded continuous index: voxel centre (i) -> i + 1, border rows 0 and dims + 1 are zero
        p = grid.to_index(pts) + 1.0
        inside = (p > 0) & (p < dims + 1)  # derivative is 0 where the point is outside the support
        p = torch.minimum(p.clamp_min(0.0), dims + 1)
        i0 = torch.minimum(p.floor(), dims)  # so that i0 + 1 <= dims + 1 stays in the padded table
        frac = p - i0
        i0 = i0.long()
        zp, yp, xp = volume.padded_zyx
        base = (i0[:, 2] * yp + i0[:, 1]) * xp + i0[:, 0]
        if b > 1:
            base = base + torch.arange(b, device=device).repeat_interleave(m) * (zp * yp * xp)
        self.order: torch.Tensor | None = None
        self._sorted: tuple | None = None
        if sort:
            # process the points in base-voxel order: table rows are then read (and the
            # gradient splat's segments built) with locality, and the splat needs no sort
            base, order = torch.sort(base)
            frac, inside = frac.index_select(0, order), inside.index_select(0, order)  # index_select: 4x x[order]
            self.order = order
            ubase, counts = torch.unique_consecutive(base, return_counts=True)
            self._sorted = (None, ubase, torch.cumsum(counts, 0) - counts)
        self.base = base  # [N]
        self.idx = base[:, None] + volume.corner_offsets  # [N, 8]
        inv_size = pts.new_tensor([1.0 / s for s in grid.voxel_size])
        (self.ax, self.dax) = _axis_pairs(frac, inside, inv_size)  # [N, 3, 2] each
        self.w = self.weights(WEIGHTS)[:, 0]  # [N, 8]
        self.n = pts.shape[0]
        self.volume = volume
        self._dw: torch.Tensor | None = None
        self._axes_last: tuple[torch.Tensor, torch.Tensor] | None = None
        self.jac: torch.Tensor | None = None  # [N, 3, C] metric Jacobian once computed

    def weights(self, selections: tuple[int, ...]) -> torch.Tensor:
        """Corner weights and their derivatives, [N, G, 8]: set g is the product over the axes of the
        per-axis weight, or its derivative (metric) where bit a of ``selections[g]`` is set (x = 1,
        y = 2, z = 4): 0 = the weights, D_WEIGHTS = d w / d x_a, MIXED_D_WEIGHTS = mixed second ones."""
        if native.usable(self.ax):
            return native.corner_weights(self.ax, self.dax, selections)
        a, d = self.ax, self.dax
        return torch.stack(
            [_outer3(*[(d if s >> i & 1 else a)[:, i] for i in range(3)]) for s in selections], dim=1
        )

    @property
    def dw(self) -> torch.Tensor:
        """d w_k / d x_a in metric units, [N, 3, 8]."""
        if self._dw is None:
            self._dw = self.weights(D_WEIGHTS)
        return self._dw

    def dw_rows(self, sl: slice) -> torch.Tensor:
        """d w_k / d x_a for the rows ``sl`` only, [k, 3, 8] (no caching; for blocked kernels).

        Computed with the points as the last (contiguous) dim, where the 2 x 2 x 2 outer
        products vectorise, then transposed.
        """
        if self._axes_last is None:
            self._axes_last = (self.ax.permute(1, 2, 0).contiguous(), self.dax.permute(1, 2, 0).contiguous())
        a, d = self._axes_last[0][..., sl], self._axes_last[1][..., sl]  # [3, 2, k]
        ax, ay, az = a[0], a[1], a[2]
        dx, dy, dz = d[0], d[1], d[2]
        out = a.new_empty(3, 2, 2, 2, a.shape[-1])
        torch.mul((az[:, None] * ay[None])[:, :, None], dx[None, None], out=out[0])
        torch.mul((az[:, None] * dy[None])[:, :, None], ax[None, None], out=out[1])
        torch.mul((dz[:, None] * ay[None])[:, :, None], ax[None, None], out=out[2])
        return out.view(3, 8, -1).permute(2, 0, 1).contiguous()

    def blend_rows(self, table: torch.Tensor, sl: slice, weights: torch.Tensor) -> torch.Tensor:
        """Like :meth:`blend` for the rows ``sl``: weights [k, G, 8] -> [k, G, C]."""
        if native.usable(table, weights):
            return native.blend(table, self.idx[sl], weights)
        k, g, _ = weights.shape
        idx = self.idx[sl][:, None, :].expand(k, g, 8).reshape(k * g, 8)
        out = F.embedding_bag(idx, table, mode="sum", per_sample_weights=weights.reshape(k * g, 8))
        return out.view(k, g, -1)

    def mixed_dw(self) -> torch.Tensor:
        """Mixed second derivatives d2 w_k / (dx_a dx_b) for (a, b) = (x,y), (x,z), (y,z): [N, 3, 8]."""
        return self.weights(MIXED_D_WEIGHTS)

    def blend(self, table: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """sum_k weights[..., k] * table[idx_k] for weights [N, G, 8] -> [N, G, C] (one fused call)."""
        if native.usable(table, weights):
            return native.blend(table, self.idx, weights)
        n, g, _ = weights.shape
        idx = self.idx if g == 1 else self.idx[:, None, :].expand(n, g, 8).reshape(n * g, 8)
        out = F.embedding_bag(idx, table, mode="sum", per_sample_weights=weights.reshape(n * g, 8).contiguous())
        return out.view(n, g, -1)

    def jacobian(self, table: torch.Tensor) -> torch.Tensor:
        """d f / d x (metric), [N, 3, C]; computed once per lookup."""
        if self.jac is None:
            self.jac = self.blend(table, self.dw)
        return self.jac

    def splat(self, sources: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """Volume gradient sum_n sum_k weights[n, k] * values[n] at row idx[n, k], as [rows, C].

        Args:
            sources: list of (values [N, C], weights [N, 8]).

        Done as two fused gathers (no scatter, no [N, 8, C] tensor): with the points sorted by
        base voxel, G[s, k] = sum_{n in segment s} weights[n, k] * values[n] is one embedding_bag
        over the sorted points (bags k-major, plus one empty bag per k that reads as zero), and
        every table row r then sums G[segment of base r - offset_k, k] over k with a second one.
        The compiled kernel (:mod:`unipad.ops.native`), where available, scatters directly.
        """
        vol = self.volume
        if native.usable(sources[0][0]):
            return native.splat(vol.table.shape[0], self.idx, sources)
        n, dev = self.n, self.base.device
        if self._sorted is None:
            sorted_base, perm = torch.sort(self.base)
            ubase, counts = torch.unique_consecutive(sorted_base, return_counts=True)
            starts = torch.cumsum(counts, 0) - counts
            self._sorted = (perm, ubase, starts)
        perm, ubase, starts = self._sorted  # perm None: the points are already in base order
        u = ubase.numel()
        ns = len(sources)
        values = sources[0][0] if ns == 1 else torch.cat([v for v, _ in sources], 0)
        # stage 1 bags (source i, corner k, segment s) + one empty bag per (i, k)
        offsets = torch.empty(ns * 8, u + 1, dtype=torch.long, device=dev)
        offsets[:, :u] = starts
        offsets[:, u] = n
        offsets += (torch.arange(ns * 8, device=dev) * n)[:, None]
        rows = torch.arange(n, device=dev) if perm is None else perm
        inp = (rows[None, :] + (torch.arange(ns, device=dev) * n)[:, None]).reshape(ns, 1, n).expand(ns, 8, n)
        psw = torch.empty(ns, 8, n, dtype=values.dtype, device=dev)
        for i, (_, w) in enumerate(sources):
            psw[i] = (w if perm is None else w.index_select(0, perm)).t()
        seg = F.embedding_bag(inp.reshape(-1), values, offsets.view(-1), mode="sum", per_sample_weights=psw.view(-1))
        # stage 2: row r gathers, for each (i, k), the bag of segment base = r - offset_k (or the empty bag)
        n_rows = vol.table.shape[0]
        omax = int(vol.corner_offsets[-1])
        rowmap = torch.full((omax + n_rows,), u, dtype=torch.long, device=dev)
        rowmap[omax + ubase] = torch.arange(u, device=dev)
        # windows[r, i] = rowmap[r + i] (a view); row r needs i = omax - offset_k for k = 0..7
        windows = rowmap.unfold(0, omax + 1, 1)  # [rows, omax + 1]
        idx2 = windows[:, omax - vol.corner_offsets]  # [rows, 8]
        bag = (torch.arange(ns * 8, device=dev) * (u + 1)).view(ns, 8)
        idx2 = (idx2[:, None, :] + bag).reshape(n_rows, ns * 8)
        return F.embedding_bag(idx2, seg, mode="sum")


class SplatSlot(NamedTuple):
    """Two placeholder outputs of :class:`ValuesFn` ([N, C] and [N, 8], zero-stride, never read) through which
    one later Function adds a splat source (values [N, C], corner weights [N, 8]) to the values' volume gradient:
    it takes the slot as inputs and returns the source as their gradient. One consumer per slot (autograd would
    sum two consumers' values and weights separately, which is not the sum of their splats)."""

    values: torch.Tensor
    weights: torch.Tensor


class ValuesFn(torch.autograd.Function):
    """f = sum_k w_k v_k (and optionally J = df/dx, and a :class:`SplatSlot`); the backward splats grad f, grad J
    and the slot's source in one splat.

    ``apply(table, points, corners, with_jacobian, with_slot=False)`` -> f [N, C], then J [N, 3, C] if
    ``with_jacobian``, then the slot's two tensors if ``with_slot`` (a tuple when more than f).
    """

    @staticmethod
    def forward(ctx, table, points, corners: Corners, with_jacobian: bool, with_slot: bool = False):
        ctx.set_materialize_grads(False)  # unused outputs (the slot, J) get no zero gradient
        if with_jacobian:
            out = corners.blend(table, corners.weights(WEIGHTS + D_WEIGHTS))  # [N, 4, C]
            f, jac = out[:, 0], out[:, 1:]
            corners.jac = jac
        else:
            f, jac = corners.blend(table, corners.w[:, None])[:, 0], None
        ctx.corners = corners
        ctx.with_jacobian, ctx.with_slot = with_jacobian, with_slot
        ctx.points_shape = points.shape
        ctx.save_for_backward(table)
        outs = (f,) + ((jac,) if with_jacobian else ())
        if with_slot:
            zero = table.new_zeros(())
            outs += (zero.expand(corners.n, table.shape[1]), zero.expand(corners.n, 8))
        return outs if len(outs) > 1 else f

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_f, *rest):
        corners: Corners = ctx.corners
        (table,) = ctx.saved_tensors
        grad_jac = rest[0] if ctx.with_jacobian else None
        slot = rest[-2:] if ctx.with_slot else (None, None)
        grad_table = grad_points = None
        if grad_f is None:
            grad_f = torch.zeros(corners.n, table.shape[1], dtype=table.dtype, device=table.device)
        grad_f = grad_f.contiguous()
        if ctx.needs_input_grad[0]:
            sources = [(grad_f, corners.w)]
            if grad_jac is not None:
                dw = corners.dw
                sources += [(grad_jac[:, a].contiguous(), dw[:, a]) for a in range(3)]
            if slot[0] is not None and slot[1] is not None:
                sources.append((slot[0].contiguous(), slot[1].contiguous()))
            grad_table = corners.splat(sources)
        if ctx.needs_input_grad[1]:
            jac = corners.jacobian(table)  # [N, 3, C]
            gp = torch.einsum("nac,nc->na", jac, grad_f)
            if grad_jac is not None:
                gp = gp + _second_order_points(corners, table, grad_jac)
            grad_points = gp.view(ctx.points_shape)
        return grad_table, grad_points, None, None, None


def _second_order_points(corners: Corners, table: torch.Tensor, grad_jac: torch.Tensor) -> torch.Tensor:
    """sum_{a, c} grad_jac[n, a, c] * d2 f_c / (dx_a dx_b) -> [N, 3] (trilinear: only mixed a != b terms)."""
    hess = corners.blend(table, corners.mixed_dw())  # [N, 3, C]: pairs (xy, xz, yz)
    h_xy, h_xz, h_yz = hess[:, 0], hess[:, 1], hess[:, 2]
    gx, gy, gz = grad_jac[:, 0], grad_jac[:, 1], grad_jac[:, 2]
    return torch.stack(
        [
            (gy * h_xy).sum(-1) + (gz * h_xz).sum(-1),
            (gx * h_xy).sum(-1) + (gz * h_yz).sum(-1),
            (gx * h_xz).sum(-1) + (gy * h_yz).sum(-1),
        ],
        dim=-1,
    )


class _ContractFn(torch.autograd.Function):
    """n = J^T g = sum_c g_c d f_c / d x  -> [N, 3] (metric), from the lookup's corners.

    ``apply(table, points, g, corners, slot_values, slot_weights)``: with a slot (the values' :class:`SplatSlot`)
    the volume gradient goes back through it, merged into the values' splat; with ``None, None`` it is splatted
    here.
    """

    @staticmethod
    def forward(ctx, table, points, g, corners: Corners, slot_values, slot_weights):
        jac = corners.jacobian(table)  # [N, 3, C]
        ctx.corners, ctx.merge = corners, slot_values is not None
        ctx.points_shape = points.shape
        ctx.save_for_backward(table, g)
        return torch.einsum("nac,nc->na", jac, g)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_n):
        corners: Corners = ctx.corners
        table, g = ctx.saved_tensors
        grad_n = grad_n.contiguous()
        grad_table = grad_points = grad_g = slot_v = slot_w = None
        if ctx.needs_input_grad[2]:
            grad_g = torch.einsum("nac,na->nc", corners.jacobian(table), grad_n)
        if ctx.needs_input_grad[4] if ctx.merge else ctx.needs_input_grad[0]:  # merged: back through the slot
            u = torch.einsum("nak,na->nk", corners.dw, grad_n)  # per-corner weight of g
            if ctx.merge:
                slot_v, slot_w = g.contiguous(), u  # summed into the values' splat
            else:
                grad_table = corners.splat([(g.contiguous(), u)])
        if ctx.needs_input_grad[1]:
            outer = grad_n[:, :, None] * g[:, None, :]  # d n_a / d J_a = g
            grad_points = _second_order_points(corners, table, outer).view(ctx.points_shape)
        return grad_table, grad_points, grad_g, None, slot_v, slot_w


class TrilinearLookup:
    """Fast lookup of one set of points, sharing corners between values, Jacobian and normals.

    Args:
        volume: a :class:`PaddedVolume` (build once per volume).
        points: [B, M, 3] metric points (their gradient is supported but costs extra gathers).

    Use :meth:`values` first, then optionally :meth:`contract` with a g that depends on those
    values (the SDF field's d sdf / d f); the contraction's volume gradient is then merged into
    the values' splat (one splat for both) through the values' :class:`SplatSlot`.
    """

    def __init__(self, volume: PaddedVolume, points: torch.Tensor):
        if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] != volume.batch:
            raise ValueError(f"points: expected [B={volume.batch}, M, 3] metric xyz, got shape {tuple(points.shape)}")
        self.volume = volume
        self.points = points
        self.shape = points.shape[:2]
        self.corners = Corners(volume, points)
        self._slot: SplatSlot | None = None  # the last values() call's slot, until a merged contract() takes it

    def values(self, with_jacobian: bool = False):
        """Features [B, M, C] (and the metric Jacobian d f / d x [B, M, C, 3] if requested)."""
        b, m = self.shape
        *out, slot_v, slot_w = ValuesFn.apply(self.volume.table, self.points, self.corners, with_jacobian, True)
        self._slot = SplatSlot(slot_v, slot_w)
        if with_jacobian:
            f, jac = out
            return f.view(b, m, -1), jac.view(b, m, 3, -1).transpose(-1, -2)
        return out[0].view(b, m, -1)

    def contract(self, g: torch.Tensor, merge: bool = True) -> torch.Tensor:
        """J^T g: sum over channels of g [B, M, C] times d f / d x -> [B, M, 3] (metric units).

        ``merge=True`` hands the volume gradient to the values' backward through the slot of the last
        :meth:`values` call (once per values call); ``merge=False`` splats it here.
        """
        b, m = self.shape
        slot = (None, None)
        if merge:
            if self._slot is None:
                raise ValueError("contract(merge=True): expected one values() call before it (its slot merges the "
                                 "splats; each slot serves one contraction), or merge=False")
            slot, self._slot = self._slot, None
        n = _ContractFn.apply(self.volume.table, self.points, g.reshape(b * m, -1), self.corners, *slot)
        return n.view(b, m, 3)


def trilinear(
    features: torch.Tensor, grid: VolumeGrid, points: torch.Tensor, with_jacobian: bool = False
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Fast trilinear lookup with zero padding.

    Args:
        features: [B, C, Z, Y, X] volume on ``grid``.
        grid: the volume grid.
        points: [B, M, 3] metric xyz, LiDAR frame.
        with_jacobian: also return d f / d x.

    Returns:
        features [B, M, C], and with ``with_jacobian`` the Jacobian [B, M, C, 3] per metre.
    """
    _check_inputs(features, grid, points)
    return TrilinearLookup(PaddedVolume(features, grid), points).values(with_jacobian)


def trilinear_reference(features: torch.Tensor, grid: VolumeGrid, points: torch.Tensor) -> torch.Tensor:
    """Plain-autograd trilinear lookup with zero padding (differentiable to any order).

    Args:
        features: [B, C, Z, Y, X] volume on ``grid``.
        grid: the volume grid.
        points: [B, M, 3] metric xyz.

    Returns:
        [B, M, C] features.
    """
    _check_inputs(features, grid, points)
    b, c, z, y, x = features.shape
    u = grid.to_index(points)  # [B, M, 3] continuous (ix, iy, iz)
    i0 = u.detach().floor()
    frac = u - i0
    i0 = i0.long()
    flat = features.reshape(b, c, z * y * x)
    dims = (x, y, z)
    out = None
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                corner = i0 + torch.tensor([dx, dy, dz], device=points.device)
                valid = torch.ones_like(corner[..., 0], dtype=torch.bool)
                for a in range(3):
                    valid = valid & (corner[..., a] >= 0) & (corner[..., a] < dims[a])
                cx, cy, cz = (corner[..., a].clamp(0, dims[a] - 1) for a in range(3))
                lin = (cz * y + cy) * x + cx  # [B, M]
                vals = torch.gather(flat, 2, lin[:, None, :].expand(b, c, lin.shape[1]))  # [B, C, M]
                wgt = 1.0
                for a, d in enumerate((dx, dy, dz)):
                    wgt = wgt * (frac[..., a] if d else 1.0 - frac[..., a])
                wgt = wgt * valid.to(frac.dtype)
                term = vals * wgt[:, None, :]
                out = term if out is None else out + term
    return out.transpose(1, 2)
