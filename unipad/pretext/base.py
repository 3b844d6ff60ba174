"""What a pre-training objective takes and returns (the interface of the ``pretext`` group).

A pretext is an ``nn.Module`` called as ``pretext(inputs, generator) -> PretextOutput`` once per step, with its own
decoder weights; the task sums ``loss_weights[k] * terms[k]`` and logs every term as ``{stage}/loss_{k}``. In
validation the task adds up ``sums`` over the epoch (and over DDP ranks) and logs ``pretext.metrics(sums)``.
Everything it needs from the encoders is in :class:`PretextInput`; it never calls them itself.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.types import BranchOutput, SensorBatch, VoxelVolume


@dataclass
class PretextInput:
    """One step's encoder outputs.

    Attributes:
        volume: the projected unified volume, features [B, C, Z, Y, X] float32 on its grid (LiDAR frame, metres);
            None for pretexts without ``needs_volume`` (the task does not build it).
        batch: the unmasked batch (targets come from it: points, calibrations, depth).
        outs: each branch's output (``masked`` [B, Z, Y, X] for the LiDAR branch's block mask); empty without
            ``needs_volume``.
        image_levels: the camera branch's FPN outputs, each [B*N, C, h_l, w_l] (fine to coarse, on the images padded
            to ``image_hw``), for pretexts with ``needs_image_features``; else None.
        image_hw: (H, W) of those padded images, with ``image_levels``; else None.
        grid: the unified grid (its ``scene_scale`` normalises metres), always set by the task.
    """

    volume: VoxelVolume | None
    batch: SensorBatch
    outs: list[BranchOutput]
    image_levels: list[torch.Tensor] | None = None
    image_hw: tuple[int, int] | None = None
    grid: VolumeGrid | None = None


@dataclass
class PretextOutput:
    """Unweighted scalar loss terms by name, and validation sums by name (float, added over batches)."""

    terms: dict[str, torch.Tensor]
    sums: dict[str, torch.Tensor] = field(default_factory=dict)


class Pretext(nn.Module):
    """Base of the pretexts: checked ``loss_weights`` and the weighted total.

    Args:
        loss_weights: weight per term; every key must be one of ``terms`` (the subclass's term names).
        terms: the term names the subclass produces.
    """

    needs_image_features = False  # True: the task hands over the camera branch's FPN levels
    # False (with needs_image_features): the task runs only the camera branch's backbone + FPN, no view transform,
    # fuser or projection (inputs.volume None, inputs.outs empty)
    needs_volume = True

    def __init__(self, loss_weights: dict[str, float], terms: tuple[str, ...]):
        super().__init__()
        self.loss_weights = {k: float(v) for k, v in dict(loss_weights).items()}
        unknown = set(self.loss_weights) - set(terms)
        if unknown:
            raise ValueError(f"pretext.loss_weights: unknown term(s) {sorted(unknown)}; expected {', '.join(terms)}")
        bad = {k: v for k, v in self.loss_weights.items() if not v >= 0}
        if bad:
            raise ValueError(f"pretext.loss_weights: {bad}: expected non-negative weights")

    def total(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        """sum_k loss_weights[k] * terms[k] (terms without a weight count 0)."""
        return sum(self.loss_weights.get(k, 0.0) * v for k, v in terms.items())

    def metrics(self, sums: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Validation metrics (name without ``val/``) from the epoch's pooled ``sums``."""
        return {}
