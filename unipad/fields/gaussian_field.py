"""Gaussian field on a feature volume: trilinear lookup at anchor points + an MLP that predicts 3D Gaussians.

For each anchor point (the Gaussian renderer places them along the rays) the looked-up volume feature
and the anchor's normalised position (metres * grid.scene_scale, as the SDF field sees it) go through
``layers`` Linear + ReLU layers of width ``width``; one linear head predicts the Gaussian's offset from its anchor, scale, rotation and opacity, and a colour head (on the hidden state and the view
direction, as 3D Gaussian splatting's view-dependent colour) predicts RGB. Activations bound every
parameter to a range the renderer can use:

* offset = max_offset * voxel * tanh(.) per world axis (metres; voxel = the grid's voxel size per axis),
* scale = voxel_min * (min_scale + (max_scale - min_scale) * sigmoid(.)) per Gaussian axis (metres),
* rotation = normalise(. + (1, 0, 0, 0)) (unit quaternion w, x, y, z; identity at zero output),
* opacity = sigmoid(.), its bias initialised to logit(init_opacity),
* colour = sigmoid(.).

Frames: anchors and offsets in metres, LiDAR frame; anchors are treated as constants (the
gradient reaches the volume through the lookup and the MLP, as for the SDF field).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import nn

from unipad.fields.sdf_field import PreparedVolume
from unipad.ops.trilinear import TrilinearLookup, trilinear_reference
from unipad.types import VoxelVolume

__all__ = ["GaussianField", "GaussianParams"]


@dataclass
class GaussianParams:
    """Gaussians predicted at anchor points [B, R, K].

    Attributes:
        means: [B, R, K, 3] centres (anchor + offset), metres, LiDAR frame.
        scales: [B, R, K, 3] standard deviations along the Gaussian's axes, metres.
        quats: [B, R, K, 4] unit quaternions (w, x, y, z), Gaussian axes -> LiDAR frame.
        opacities: [B, R, K] in (0, 1).
        rgb: [B, R, K, 3] colours in (0, 1), or None when colour was not requested.
    """

    means: torch.Tensor
    scales: torch.Tensor
    quats: torch.Tensor
    opacities: torch.Tensor
    rgb: torch.Tensor | None = None


class GaussianField(nn.Module):
    """Predicts one 3D Gaussian per anchor point from the volume feature there.

    Args:
        in_channels: C, channels of the volume features.
        layers: hidden Linear + ReLU layers (>= 1).
        width: hidden width.
        max_offset: largest offset of a Gaussian from its anchor, in voxels per axis (> 0).
        min_scale, max_scale: range of the Gaussian's standard deviations, in units of the smallest
            voxel edge (0 < min_scale < max_scale).
        init_opacity: opacity at initialisation (the opacity head's bias), in (0, 1).
        lookup: "fast" (the fused trilinear lookup) or "reference" (plain autograd lookup).
    """

    def __init__(
        self,
        in_channels: int = 32,
        layers: int = 2,
        width: int = 16,
        max_offset: float = 0.5,
        min_scale: float = 0.05,
        max_scale: float = 1.0,
        init_opacity: float = 0.1,
        lookup: str = "fast",
    ):
        super().__init__()
        for name, v in {"in_channels": in_channels, "layers": layers, "width": width}.items():
            if int(v) < 1:
                raise ValueError(f"{name}={v}: expected a positive integer")
        if not (max_offset > 0 and math.isfinite(max_offset)):
            raise ValueError(f"max_offset={max_offset}: expected a finite number of voxels > 0")
        if not 0 < min_scale < max_scale or not math.isfinite(max_scale):
            raise ValueError(f"min_scale={min_scale}, max_scale={max_scale}: expected 0 < min_scale < max_scale")
        if not 0 < init_opacity < 1:
            raise ValueError(f"init_opacity={init_opacity}: expected a value in (0, 1)")
        if lookup not in ("fast", "reference"):
            raise ValueError(f"lookup={lookup!r}: expected 'fast' or 'reference'")
        self.in_channels, self.lookup = int(in_channels), lookup
        self.max_offset, self.min_scale, self.max_scale = float(max_offset), float(min_scale), float(max_scale)
        # the first layer on [feature, position] and the colour head on [hidden, view direction] are each
        # split in two Linears (the same maps; no concatenated copy of the inputs, one direction term per ray)
        self.position = nn.Linear(3, width, bias=False)
        dims = [in_channels] + [width] * layers
        self.hidden = nn.ModuleList([nn.Linear(a, b) for a, b in itertools.pairwise(dims)])
        self.geometry = nn.Linear(width, 3 + 3 + 4 + 1)  # offset, scale, rotation, opacity
        self.colour = nn.Linear(width, 3)
        self.colour_dir = nn.Linear(3, 3, bias=False)
        with torch.no_grad():
            self.geometry.bias[-1] = math.log(init_opacity / (1 - init_opacity))

    def prepare(self, volume: VoxelVolume) -> PreparedVolume:
        """Pad/re-layout the volume once for several queries."""
        if volume.features.dim() != 5 or volume.features.shape[1] != self.in_channels:
            raise ValueError(
                f"volume.features: expected [B, {self.in_channels}, Z, Y, X], got {tuple(volume.features.shape)}"
            )
        return PreparedVolume(volume, fast=self.lookup == "fast")

    def query(
        self, prepared: PreparedVolume, anchors: torch.Tensor, view_dirs: torch.Tensor | None, need_rgb: bool
    ) -> GaussianParams:
        """Gaussians at anchors [B, R, K, 3] (metres); view_dirs [B, R, 3] unit vectors (needed for colour)."""
        if anchors.dim() != 4 or anchors.shape[-1] != 3 or anchors.shape[0] != prepared.features.shape[0]:
            raise ValueError(
                f"anchors: expected [B={prepared.features.shape[0]}, R, K, 3] metric xyz, got {tuple(anchors.shape)}"
            )
        if need_rgb and (view_dirs is None or tuple(view_dirs.shape) != tuple(anchors.shape[:2]) + (3,)):
            got = None if view_dirs is None else tuple(view_dirs.shape)
            raise ValueError(f"view_dirs: expected [B, R, 3] = {tuple(anchors.shape[:2]) + (3,)}, got {got}")
        B, R, K, _ = anchors.shape
        pts = anchors.detach().reshape(B, R * K, 3)
        if prepared.padded is not None:
            f = TrilinearLookup(prepared.padded, pts).values()
        else:
            f = trilinear_reference(prepared.features, prepared.grid, pts)
        grid = prepared.grid
        h = f.reshape(B, R, K, -1)
        for i, lin in enumerate(self.hidden):
            h = lin(h) + self.position(anchors.detach() * grid.scene_scale) if i == 0 else lin(h)
            h = torch.relu(h)
        g = self.geometry(h)
        voxel = g.new_tensor(grid.voxel_size)
        offset = torch.tanh(g[..., 0:3]) * (self.max_offset * voxel)
        unit = float(min(grid.voxel_size))
        scales = unit * (self.min_scale + (self.max_scale - self.min_scale) * torch.sigmoid(g[..., 3:6]))
        identity = g.new_tensor([1.0, 0.0, 0.0, 0.0])
        quats = nn.functional.normalize(g[..., 6:10] + identity, dim=-1)
        opacities = torch.sigmoid(g[..., 10])
        rgb = None
        if need_rgb:
            rgb = torch.sigmoid(self.colour(h) + self.colour_dir(view_dirs)[:, :, None, :])
        return GaussianParams(anchors.detach() + offset, scales, quats, opacities, rgb)
