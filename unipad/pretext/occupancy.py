"""Occupancy along the LiDAR rays (ALSO: Boulch et al., CVPR 2023), decoded from the unified volume.

Query points are drawn as ALSO's ``CreatePoints``: for randomly chosen LiDAR returns p (ray from the LiDAR origin,
unit direction u), a third each (query k is of kind k mod 3)

- just behind the return, ``p + delta * s * u`` (s ~ U(0, 1)): occupied (label 1),
- just before it, ``p - delta * s * u``: empty (label 0),
- anywhere in front of it, ``s * p``: empty (label 0).

ALSO's decoder reads the latent vectors of the input points within 1 m of the query and the relative position;
here the latent is the volume's trilinear feature at the query and the position is the query's offset from its
voxel centre (voxel units), through the same three-layer MLP. Its two outputs are the occupancy logit (BCE) and,
as ALSO's nuScenes recipe, the intensity of the return for the points beside it (L1 on intensity / 255).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from unipad.data.points import INTENSITY
from unipad.geometry import VolumeGrid, inside_box
from unipad.ops.trilinear import trilinear
from unipad.pretext.base import Pretext, PretextInput, PretextOutput
from unipad.rays.bundle import choose


@dataclass
class OccupancyQueries:
    """Query points of a batch, [B, Q] each (Q = queries per frame; padding where ``valid`` is False).

    Attributes:
        points: [B, Q, 3] LiDAR frame, metres.
        occupied: [B, Q] bool label (True = behind the return).
        intensity: [B, Q] the return's intensity / 255 for the points beside it, -1 for the free-space ones.
        valid: [B, Q] bool, a real query inside the grid's box.
    """

    points: torch.Tensor
    occupied: torch.Tensor
    intensity: torch.Tensor
    valid: torch.Tensor


def ray_queries(
    points: torch.Tensor,
    points_batch: torch.Tensor,
    batch_size: int,
    n_queries: int,
    delta: float,
    generator: torch.Generator,
    grid: VolumeGrid | None = None,
    min_range: float = 1.0,
) -> OccupancyQueries:
    """ALSO's query points along the rays from the LiDAR origin (0, 0, 0) to the returns.

    Args:
        points: [P, 3+F] packed LiDAR points (x, y, z, intensity 0..255, ...), LiDAR frame.
        points_batch: [P] long frame index.
        batch_size: B.
        n_queries: Q queries per frame, from Q distinct returns (fewer returns: padding).
        delta: the distance in metres around the return for the occupied / empty pair (ALSO: 0.1 m).
        generator: the stream of the return choice and the offsets.
        grid: returns outside its box are not used, nor queries that leave it (None: no box).
        min_range: returns closer than this (metres) are not used (the LiDAR's own body).
    """
    if n_queries < 3:
        raise ValueError(f"pretext.queries_per_frame={n_queries}: expected at least 3 (one of each kind)")
    if not delta > 0:
        raise ValueError(f"pretext.delta={delta}: expected a positive distance in metres")
    xyz = points[:, :3]
    usable = (xyz.norm(dim=-1) > min_range) & inside_box(grid, xyz)
    idx, valid = zip(*(choose(usable & (points_batch == b), n_queries, generator) for b in range(batch_size)))
    idx, valid = torch.stack(idx), torch.stack(valid)  # [B, Q]
    p = xyz[idx]
    u = F.normalize(p, dim=-1)
    s = torch.rand(idx.shape, generator=generator, device=generator.device, dtype=p.dtype).to(p.device)[..., None]
    # 0 behind (occupied), 1 just before, 2 in front anywhere; cycled so that padding takes from every kind
    kind = (torch.arange(n_queries, device=p.device) % 3).expand_as(idx)
    q = torch.where((kind == 0)[..., None], p + delta * s * u, torch.where((kind == 1)[..., None], p - delta * s * u, s * p))
    if points.shape[1] > INTENSITY:
        near = points[idx, INTENSITY].to(p.dtype) / 255.0
    else:
        near = torch.full_like(s[..., 0], -1.0)
    intensity = torch.where(kind < 2, near, torch.full_like(near, -1.0))
    return OccupancyQueries(q, kind == 0, intensity, valid & inside_box(grid, q))


def voxel_offsets(grid: VolumeGrid, xyz: torch.Tensor) -> torch.Tensor:
    """[..., 3] offset of metric points xyz [..., 3] from the centre of the voxel they fall in, in voxel units
    (each coordinate in [-0.5, 0.5))."""
    u = grid.to_index(xyz) + 0.5
    return u - u.floor() - 0.5


class PointDecoder(nn.Module):
    """ALSO's decoder shape: [latent, position] -> Linear -> (ReLU, Linear) x 2 -> ReLU -> Linear to ``outputs``.

    Args:
        in_channels: latent channels (the volume's C).
        width: hidden width.
        outputs: output channels.
    """

    def __init__(self, in_channels: int, width: int, outputs: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_channels + 3, width), nn.ReLU(),
            nn.Linear(width, width), nn.ReLU(),
            nn.Linear(width, width), nn.ReLU(),
            nn.Linear(width, outputs),
        )

    def forward(self, latent: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        """latent [..., C], position [..., 3] -> [..., outputs]."""
        return self.net(torch.cat([latent, position], dim=-1))


class OccupancyPretext(Pretext):
    """ALSO-style occupancy of query points around the LiDAR returns.

    Args:
        in_channels: the volume's channels (``neck.out_channels``).
        width: decoder width (ALSO: the latent size, 128).
        queries_per_frame: query points per frame (ALSO: 2048 "non-manifold" points).
        delta: metres around each return (ALSO: 0.1).
        min_range: returns closer than this are not used (metres).
        loss_weights: ``occupancy`` (BCE) and ``intensity`` (L1; ALSO's nuScenes recipe: 1 and 1).
    """

    def __init__(
        self,
        in_channels: int,
        width: int = 128,
        queries_per_frame: int = 2048,
        delta: float = 0.1,
        min_range: float = 1.0,
        loss_weights: dict[str, float] | None = None,
    ):
        super().__init__(loss_weights or {"occupancy": 1.0, "intensity": 1.0}, ("occupancy", "intensity"))
        self.queries_per_frame, self.delta, self.min_range = int(queries_per_frame), float(delta), float(min_range)
        self.decoder = PointDecoder(int(in_channels), int(width), 2)

    def forward(self, inputs: PretextInput, generator: torch.Generator) -> PretextOutput:
        vol, batch = inputs.volume, inputs.batch
        qs = ray_queries(batch.points, batch.points_batch, batch.batch_size, self.queries_per_frame, self.delta,
                         generator, vol.grid, self.min_range)
        latent = trilinear(vol.features, vol.grid, qs.points)  # [B, Q, C]
        out = self.decoder(latent, voxel_offsets(vol.grid, qs.points))  # [B, Q, 2]
        logit, intensity = out[..., 0], out[..., 1]
        v = qs.valid
        label = qs.occupied.to(logit.dtype)
        bce = F.binary_cross_entropy_with_logits(logit, label, reduction="none")
        has_i = v & (qs.intensity >= 0)
        terms = {
            "occupancy": (bce * v).sum() / v.sum().clamp_min(1),
            "intensity": ((intensity - qs.intensity).abs() * has_i).sum() / has_i.sum().clamp_min(1),
        }
        correct = ((logit > 0) == qs.occupied) & v
        sums = {"occ_correct": correct.sum(), "occ_count": v.sum(),
                "occ_true_pos": (correct & qs.occupied).sum(), "occ_pos": (v & qs.occupied).sum()}
        return PretextOutput(terms, sums)

    def metrics(self, sums: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``occupancy_acc`` over every query and ``occupancy_recall`` of the occupied ones."""
        return {"occupancy_acc": sums["occ_correct"] / sums["occ_count"].clamp_min(1),
                "occupancy_recall": sums["occ_true_pos"] / sums["occ_pos"].clamp_min(1)}
