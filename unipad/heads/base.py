"""What every detection head gives the detection task: raw outputs, weighted losses, decoded boxes.

A head maps the fine-tune's volume (``VoxelVolume`` [B, C, Z, Y, X]) to its raw output; during training
it may also read the frame's ground truth (the query head's denoising queries). The task sums
``loss(...)`` (already weighted) and hands ``decode(...)`` to the devkit.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch

from unipad.types import VoxelVolume


@dataclass
class Detections:
    """Decoded boxes of one frame (LiDAR frame): boxes [K, 9], scores [K] in (0, 1), labels [K] long 0..9."""

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor


class DetectionHead(Protocol):
    """The interface of ``heads.center_head.CenterHead`` and ``heads.uvtr_head.UVTRHead``."""

    def __call__(self, volume: VoxelVolume, boxes: Sequence[torch.Tensor] | None = None,
                 labels: Sequence[torch.Tensor] | None = None) -> Any:
        """Raw output; ``boxes`` [M_b, 9] / ``labels`` [M_b] per frame are given in training only."""

    def loss(self, out: Any, boxes: Sequence[torch.Tensor], labels: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        """Weighted loss terms by name (the task adds them up)."""

    def decode(self, out: Any) -> list[Detections]:
        """Boxes, scores and labels per frame, ready for the devkit."""
