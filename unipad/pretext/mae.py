"""Masked point reconstruction (GD-MAE: Yang et al., CVPR 2023; Voxel-MAE: Hess et al., WACV-W 2023).

The input mask is the LiDAR branch's block mask (``mask=point_blocks``; the same draw as the rendering objective).
Every masked unified voxel that held points is decoded from its own volume feature into ``points_per_voxel``
points, compared by Chamfer distance with (up to ``max_target_points`` of) the points it held, in voxel units
(offsets from the voxel centre divided by the voxel size, so the loss does not depend on the grid). With the
paper's block (one unified voxel) a voxel is a block. Voxel-MAE's second term, the occupancy of the voxels the
encoder did not see (masked: occupied, empty: not), is a 1x1x1 conv with a class-balanced BCE.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from unipad.geometry import _rank_in_groups
from unipad.losses.chamfer import chamfer_distance
from unipad.pretext.base import Pretext, PretextInput, PretextOutput
from unipad.types import VoxelVolume


def masked_voxel_targets(
    points: torch.Tensor,
    points_batch: torch.Tensor,
    masked: torch.Tensor,
    volume: VoxelVolume,
    max_points: int,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The points of every masked voxel that has any, as padded sets in voxel units.

    Args:
        points: [P, >=3] packed LiDAR points, LiDAR frame; points_batch: [P] long frame index.
        masked: [B, Z, Y, X] bool masked unified voxels (the LiDAR branch's ``masked``).
        volume: the unified volume (its grid places the points).
        max_points: at most this many points per voxel (a random subset from ``generator``).

    Returns:
        (coords [V, 4] long (b, z, y, x) of the V masked voxels with points, targets [V, M, 3] offsets from the
        voxel centre / voxel size, target_mask [V, M] bool, occupied [B, Z, Y, X] bool: voxels holding any point)
        with M = min(max_points, most points in one voxel).
    """
    grid = volume.grid
    B = masked.shape[0]
    Z, Y, X = grid.shape_zyx
    zyx, inside = grid.voxel_coords(points[:, :3])
    b = points_batch.long()
    key = ((b * Z + zyx[:, 0]) * Y + zyx[:, 1]) * X + zyx[:, 2]
    occupied = torch.zeros(B * Z * Y * X, dtype=torch.bool, device=points.device)
    occupied[key[inside]] = True
    sel = inside & masked.flatten()[key.clamp(0, B * Z * Y * X - 1)]
    xyz, key = points[sel, :3], key[sel]
    voxels, inverse = torch.unique(key, sorted=True, return_inverse=True)
    score = torch.rand(len(key), generator=generator, device=generator.device).to(key.device)
    rank = _rank_in_groups(inverse, torch.argsort(inverse.double() + score.double() * 0.5))  # random rank per voxel
    keep = rank < max_points
    M = int(min(max_points, rank.max().item() + 1)) if len(rank) else 1
    coords = torch.stack([voxels // (Z * Y * X), (voxels // (Y * X)) % Z, (voxels // X) % Y, voxels % X], dim=1)
    centres = grid.voxel_centres(dtype=xyz.dtype, device=xyz.device)[coords[:, 1], coords[:, 2], coords[:, 3]]
    size = xyz.new_tensor(grid.voxel_size)
    targets = xyz.new_zeros(len(voxels), M, 3)
    mask = torch.zeros(len(voxels), M, dtype=torch.bool, device=xyz.device)
    targets[inverse[keep], rank[keep]] = (xyz[keep] - centres[inverse[keep]]) / size
    mask[inverse[keep], rank[keep]] = True
    return coords, targets, mask, occupied.view(B, Z, Y, X)


def balanced_bce(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """(mean BCE over the positives + mean over the negatives) / 2 of [N] logits and bool labels (a missing class
    counts 0)."""
    bce = F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype), reduction="none")
    pos, neg = labels, ~labels
    return ((bce * pos).sum() / pos.sum().clamp_min(1) + (bce * neg).sum() / neg.sum().clamp_min(1)) / 2


class MaskedPointPretext(Pretext):
    """Chamfer reconstruction of the masked points, plus masked-voxel occupancy.

    Args:
        in_channels: the volume's channels (``neck.out_channels``).
        width: hidden width of the point decoder.
        points_per_voxel: K points predicted per masked voxel.
        max_target_points: M, at most this many true points per voxel (random subset).
        loss_weights: ``chamfer`` and ``occupancy`` (0 = GD-MAE's Chamfer alone).
    """

    def __init__(
        self,
        in_channels: int,
        width: int = 128,
        points_per_voxel: int = 16,
        max_target_points: int = 32,
        loss_weights: dict[str, float] | None = None,
    ):
        super().__init__(loss_weights or {"chamfer": 1.0, "occupancy": 1.0}, ("chamfer", "occupancy"))
        for key, v in (("points_per_voxel", points_per_voxel), ("max_target_points", max_target_points)):
            if int(v) < 1:
                raise ValueError(f"pretext.{key}={v}: expected a positive number of points")
        self.k, self.max_target_points = int(points_per_voxel), int(max_target_points)
        c = int(in_channels)
        self.points = nn.Sequential(nn.Linear(c, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(),
                                    nn.Linear(width, self.k * 3))
        self.occupancy = nn.Conv3d(c, 1, kernel_size=1)

    def forward(self, inputs: PretextInput, generator: torch.Generator) -> PretextOutput:
        masked = next((o.masked for o in inputs.outs if o.masked is not None), None)
        if masked is None:
            raise ValueError("pretext=mae: no branch masks its input; it needs the LiDAR block mask "
                             "(modality=lidar or fusion, mask=point_blocks)")
        vol, batch = inputs.volume, inputs.batch
        coords, target, target_mask, occupied = masked_voxel_targets(
            batch.points, batch.points_batch, masked, vol, self.max_target_points, generator)
        feats = vol.features.permute(0, 2, 3, 4, 1)[coords[:, 0], coords[:, 1], coords[:, 2], coords[:, 3]]  # [V, C]
        pred = self.points(feats).view(-1, self.k, 3)  # [V, K, 3] voxel units
        cd, defined = chamfer_distance(pred, target, None, target_mask)
        n = defined.sum()
        unseen = masked | ~occupied  # what the encoder did not see: masked voxels and empty ones
        logits = self.occupancy(vol.features)[:, 0]
        terms = {"chamfer": cd.sum() / n.clamp_min(1), "occupancy": balanced_bce(logits[unseen], occupied[unseen])}
        size = pred.new_tensor(vol.grid.voxel_size)
        with torch.no_grad():  # the readable metric: plain distances in metres
            cd_m, _ = chamfer_distance(pred * size, target * size, None, target_mask, squared=False)
        hit = (logits > 0) & occupied & masked
        sums = {"chamfer_sum": cd.detach().sum(), "chamfer_m_sum": cd_m.sum(), "chamfer_count": n,
                "masked_occ_hit": hit.sum(), "masked_occ_count": (occupied & masked).sum()}
        return PretextOutput(terms, sums)

    def metrics(self, sums: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``chamfer`` (squared, voxel units: the loss), ``chamfer_m`` (plain distances, metres; the two directions
        added) and ``masked_occupancy_recall`` (occupied masked voxels predicted occupied)."""
        n = sums["chamfer_count"].clamp_min(1)
        return {"chamfer": sums["chamfer_sum"] / n, "chamfer_m": sums["chamfer_m_sum"] / n,
                "masked_occupancy_recall": sums["masked_occ_hit"] / sums["masked_occ_count"].clamp_min(1)}
