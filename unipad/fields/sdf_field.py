"""SDF field on a feature volume: trilinear lookup + SDF MLP + RGB MLP, with analytic normals.

Structure (the official decoder's):

* SDF MLP, ``sdf_layers`` linear layers of width ``sdf_width``: the normalised position goes through
  one ``Linear(3 -> W)``; before every linear layer the looked-up feature is added through its own
  ``Linear(C -> W)``; Softplus(beta) between layers; the last layer outputs 1 SDF value and
  ``geo_feat_dim`` geometry features.
* RGB MLP, ``rgb_layers`` linear layers of width ``rgb_width`` in the same injection style: position
  through ``Linear(3 -> W)``, the input [view dir (3), feature (C), SDF gradient (3), geometry
  feature (G)] added before every layer through its own Linear, ReLU between layers, sigmoid out.

Frames: points come in metres (LiDAR frame) and are treated as constants; the MLPs see the
normalised position x_n = x * grid.scene_scale, SDF values are in normalised units and
``gradients`` are d sdf / d x_n.

Two execution paths with the same parameters and (up to rounding) the same outputs:

* ``lookup="fast"``: the fast lookup of :mod:`unipad.ops.trilinear` plus one hand-written
  autograd Function for both MLPs (:mod:`unipad.ops.fused_mlp`). Composed weights (each
  feature injection multiplied into the layer that consumes it) turn all injections of an MLP
  into one matmul.
  The SDF gradient is computed analytically: the SDF MLP's vector-Jacobian product written as
  forward ops (d sdf / d f and the direct position term) contracted with the lookup Jacobian of
  the same 8 corners; the backward contains the second-order terms, so training never runs a
  double backward, and the normal's volume gradient is merged into the lookup's single splat (it
  travels as the gradient of the lookup's splat slot, :class:`unipad.ops.trilinear.SplatSlot`).
  On CPU the head runs in a compiled C kernel (:mod:`unipad.ops.field_mlp`), else in blocks of
  ``fused_mlp.CHUNK_ROWS`` with preallocated scratch; ``fused_mlp.set_backend("compile")`` runs it
  as ``torch.compile``-d torch ops instead (the GPU path).
* ``lookup="reference"``: the plain official-style modules, the gather-based lookup and
  ``torch.autograd.grad(create_graph=True)`` for the gradient (the baseline and the test oracle).
"""
from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.ops.fused_mlp import FusedConfig, FusedFieldFn, compiled_head, composed_weights, resolve_backend
from unipad.ops.permute_rows import permute_rows
from unipad.ops.trilinear import Corners, PaddedVolume, ValuesFn, trilinear_reference
from unipad.types import FieldOutput, VoxelVolume

__all__ = ["PreparedVolume", "SDFField"]


class PreparedVolume:
    """A volume made ready for repeated queries (the fast path pads it once).

    Attributes:
        features: [B, C, Z, Y, X] original features.
        grid: the volume grid.
        padded: :class:`PaddedVolume` for the fast path, or None for the reference path.
    """

    def __init__(self, volume: VoxelVolume, fast: bool):
        self.features = volume.features
        self.grid: VolumeGrid = volume.grid
        self.padded = PaddedVolume(volume.features, volume.grid) if fast else None


class SDFField(nn.Module):
    """SDF + colour field queried on a feature volume.

    Args:
        in_channels: C, channels of the volume features.
        sdf_layers: linear layers of the SDF MLP (>= 1).
        sdf_width: hidden width of the SDF MLP.
        geo_feat_dim: geometry features output next to the SDF (fed to the RGB MLP).
        rgb_layers: linear layers of the RGB MLP (>= 1).
        rgb_width: hidden width of the RGB MLP.
        softplus_beta: beta of the SDF MLP's Softplus.
        lookup: "fast" (fused kernels, analytic normals) or "reference" (plain autograd).
    """

    def __init__(
        self,
        in_channels: int = 32,
        sdf_layers: int = 6,
        sdf_width: int = 16,
        geo_feat_dim: int = 16,
        rgb_layers: int = 4,
        rgb_width: int = 16,
        softplus_beta: float = 100.0,
        lookup: str = "fast",
    ):
        super().__init__()
        sizes = dict(in_channels=in_channels, sdf_layers=sdf_layers, sdf_width=sdf_width)
        sizes.update(rgb_layers=rgb_layers, rgb_width=rgb_width)
        for name, v in sizes.items():
            if int(v) < 1:
                raise ValueError(f"{name}={v}: expected a positive integer")
        if geo_feat_dim < 0:
            raise ValueError(f"geo_feat_dim={geo_feat_dim}: expected >= 0")
        if softplus_beta <= 0:
            raise ValueError(f"softplus_beta={softplus_beta}: expected > 0")
        if lookup not in ("fast", "reference"):
            raise ValueError(f"lookup={lookup!r}: expected 'fast' or 'reference'")
        self.in_channels, self.geo_feat_dim = in_channels, geo_feat_dim
        self.sdf_width, self.rgb_width = sdf_width, rgb_width
        self.beta = float(softplus_beta)
        self.lookup = lookup
        out = 1 + geo_feat_dim
        self.sdf_fc_p = nn.Linear(3, sdf_width)
        self.sdf_fc_c = nn.ModuleList([nn.Linear(in_channels, sdf_width) for _ in range(sdf_layers)])
        self.sdf_lins = nn.ModuleList(
            [nn.Linear(sdf_width, sdf_width) for _ in range(sdf_layers - 1)] + [nn.Linear(sdf_width, out)]
        )
        rgb_in = 3 + in_channels + 3 + geo_feat_dim
        self.rgb_fc_p = nn.Linear(3, rgb_width)
        self.rgb_fc_c = nn.ModuleList([nn.Linear(rgb_in, rgb_width) for _ in range(rgb_layers)])
        self.rgb_lins = nn.ModuleList(
            [nn.Linear(rgb_width, rgb_width) for _ in range(rgb_layers - 1)] + [nn.Linear(rgb_width, 3)]
        )

    # ----- public API ----------------------------------------------------------------------------
    def prepare(self, volume: VoxelVolume) -> PreparedVolume:
        """Pad/re-layout the volume once for several queries (see :meth:`query`)."""
        if volume.features.dim() != 5 or volume.features.shape[1] != self.in_channels:
            raise ValueError(
                f"volume.features: expected [B, {self.in_channels}, Z, Y, X], got {tuple(volume.features.shape)}"
            )
        return PreparedVolume(volume, fast=self.lookup == "fast")

    def forward(
        self,
        volume: VoxelVolume,
        points: torch.Tensor,
        view_dirs: torch.Tensor | None = None,
        need_gradients: bool = False,
        need_rgb: bool = False,
    ) -> FieldOutput:
        """Query the field.

        Args:
            volume: features [B, C, Z, Y, X] on its grid.
            points: [B, R, S, 3] sample points, metres, LiDAR frame (treated as constants).
            view_dirs: [B, R, 3] unit ray directions (needed for colour).
            need_gradients: also return d sdf / d x_n. When False no gradient work is done.
            need_rgb: also return colour (implies gradients: the RGB MLP takes the normal).

        Returns:
            FieldOutput with sdf [B, R, S] (normalised units), rgb [B, R, S, 3] or None and
            gradients [B, R, S, 3] (d sdf / d x_n) or None.
        """
        return self.query(self.prepare(volume), points, view_dirs, need_gradients, need_rgb)

    def query(
        self,
        prepared: PreparedVolume,
        points: torch.Tensor,
        view_dirs: torch.Tensor | None = None,
        need_gradients: bool = False,
        need_rgb: bool = False,
    ) -> FieldOutput:
        """Like :meth:`forward` on a volume already passed through :meth:`prepare`."""
        if points.dim() != 4 or points.shape[-1] != 3:
            raise ValueError(f"points: expected [B, R, S, 3] metric xyz, got shape {tuple(points.shape)}")
        if points.shape[0] != prepared.features.shape[0]:
            raise ValueError(f"points: batch {points.shape[0]} != volume batch {prepared.features.shape[0]}")
        if need_rgb:
            if view_dirs is None:
                raise ValueError("view_dirs: required when need_rgb=True")
            if tuple(view_dirs.shape) != tuple(points.shape[:2]) + (3,):
                raise ValueError(
                    f"view_dirs: expected [B, R, 3] = {tuple(points.shape[:2]) + (3,)}, got {tuple(view_dirs.shape)}"
                )
            need_gradients = True
        if self.lookup == "fast":
            if prepared.padded is None:
                raise ValueError("prepared: built for the reference lookup; call prepare() of this field")
            return self._query_fast(prepared, points, view_dirs, need_gradients, need_rgb)
        return self._query_reference(prepared, points, view_dirs, need_gradients, need_rgb)

    # ----- paths ---------------------------------------------------------------------------------
    def _query_fast(self, prepared, points, view_dirs, need_gradients, need_rgb) -> FieldOutput:
        B, R, S, _ = points.shape
        grid = prepared.grid
        flat = points.detach().reshape(B, R * S, 3)
        # the kernel runs over the points sorted by base voxel (cache locality, sort-free splat)
        corners = Corners(prepared.padded, flat, sort=True)
        order = corners.order
        pts = flat.reshape(-1, 3).index_select(0, order)
        table = prepared.padded.table
        x = pts * grid.scene_scale
        M, b, P, H = composed_weights(self.sdf_fc_p, self.sdf_fc_c, self.sdf_lins, None if need_rgb else 1)
        params = [M, b, P, *H]
        dirs = None
        if need_rgb:
            Mr, c, Pr, Hr = composed_weights(self.rgb_fc_p, self.rgb_fc_c, self.rgb_lins, None)
            C = self.in_channels
            Mf = Mr[:, 3 : 3 + C]
            Mu = torch.cat([Mr[:, :3], Mr[:, 3 + C :]], 1)  # over (dir, normal, geo)
            params += [Mf, Mu, c, Pr, *Hr]
            dirs = view_dirs[:, :, None, :].expand(B, R, S, 3).reshape(-1, 3).index_select(0, order)
        cfg = FusedConfig(
            sdf_width=self.sdf_width,
            sdf_out=M.shape[0] - len(H) * self.sdf_width,
            n_sdf=len(H),
            beta=self.beta,
            normals=bool(need_gradients),
            rgb=bool(need_rgb),
            rgb_width=self.rgb_width,
            n_rgb=len(self.rgb_lins) - 1,
            scale=grid.scene_scale,
        )
        if resolve_backend(pts, cfg.n_sdf) == "compile":  # the head as compiled torch ops (GPUs)
            fj = ValuesFn.apply(table, pts, corners, cfg.normals)
            f, jac = fj if cfg.normals else (fj, None)
            outs = compiled_head()(cfg, f, x, jac, dirs, *params)
        else:
            f, *slot = ValuesFn.apply(table, pts, corners, False, True)  # slot: the normal's volume gradient
            outs = FusedFieldFn.apply(cfg, corners, table, f, *slot, x, dirs, *params)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(order.numel(), device=order.device)
        sdf = permute_rows(outs[0], inverse, order).view(B, R, S)
        grad = permute_rows(outs[1], inverse, order).view(B, R, S, 3) if need_gradients else None
        rgb = permute_rows(outs[-1], inverse, order).view(B, R, S, 3) if need_rgb else None
        return FieldOutput(sdf=sdf, rgb=rgb, gradients=grad)

    def _sdf_reference(self, x: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        h = self.sdf_fc_p(x)
        n = len(self.sdf_lins)
        for l in range(n):
            h = self.sdf_lins[l](h + self.sdf_fc_c[l](f))
            if l < n - 1:
                h = F.softplus(h, beta=self.beta)
        return h

    def _rgb_reference(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        h = self.rgb_fc_p(x)
        n = len(self.rgb_lins)
        for l in range(n):
            h = self.rgb_lins[l](h + self.rgb_fc_c[l](c))
            if l < n - 1:
                h = torch.relu(h)
        return torch.sigmoid(h)

    def _query_reference(self, prepared, points, view_dirs, need_gradients, need_rgb) -> FieldOutput:
        B, R, S, _ = points.shape
        scale = prepared.grid.scene_scale
        outer_grad = torch.is_grad_enabled()
        with torch.enable_grad() if need_gradients else contextlib.nullcontext():
            x = (points.detach() * scale).reshape(B, R * S, 3)
            if need_gradients:
                x.requires_grad_(True)
            f = trilinear_reference(prepared.features, prepared.grid, x / scale)
            out = self._sdf_reference(x, f)
            sdf = out[..., 0]
            grad = rgb = None
            if need_gradients:
                (grad,) = torch.autograd.grad(sdf, x, torch.ones_like(sdf), create_graph=outer_grad)
            if need_rgb:
                dirs = view_dirs[:, :, None, :].expand(B, R, S, 3).reshape(B, R * S, 3)
                rgb = self._rgb_reference(x, torch.cat([dirs, f, grad, out[..., 1:]], -1)).view(B, R, S, 3)
        res = FieldOutput(
            sdf=sdf.view(B, R, S),
            rgb=rgb,
            gradients=None if grad is None else grad.view(B, R, S, 3),
        )
        if not outer_grad:
            res = FieldOutput(*(None if t is None else t.detach() for t in (res.sdf, res.rgb, res.gradients)))
        return res
