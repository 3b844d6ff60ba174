"""Feature pyramid network (Lin et al. 2017), mmdet ``FPN`` semantics, plain torch.

For input levels ``start_level .. L-1``: lateral 1x1 conv to ``out_channels``; top-down
pass ``lat[l] += nearest_upsample(lat[l + 1], size of lat[l])`` from the coarsest level
down; a 3x3 conv (padding 1) per level. If ``num_outs`` exceeds the number of used levels,
extra coarser outputs are made by stride-2 subsampling of the last output (mmdet's
``add_extra_convs=False``: ``max_pool2d(kernel 1, stride 2)``). Convs have biases, no
norm / activation; xavier-uniform init, zero bias (mmdet's defaults).

The FPN is dense (as in the official pre-training, where only the backbone is masked):
masked positions of the backbone output are zero going in but not coming out.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class FPN(nn.Module):
    """Top-down feature pyramid.

    Args:
        in_channels: channels of each input level (fine to coarse).
        out_channels: channels of every output level.
        num_outs: number of outputs (default: ``len(in_channels) - start_level``); must be
            >= the number of used levels.
        start_level: first input level used (earlier ones are ignored).
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        out_channels: int = 256,
        num_outs: int | None = None,
        start_level: int = 0,
    ):
        super().__init__()
        in_channels = [int(c) for c in in_channels]
        if not in_channels or min(in_channels) <= 0:
            raise ValueError(f"in_channels={in_channels}: expected a non-empty list of positive ints")
        if not 0 <= start_level < len(in_channels):
            raise ValueError(f"start_level={start_level}: expected 0..{len(in_channels) - 1}")
        if out_channels <= 0:
            raise ValueError(f"out_channels={out_channels}: expected a positive int")
        used = len(in_channels) - start_level
        num_outs = used if num_outs is None else int(num_outs)
        if num_outs < used:
            raise ValueError(f"num_outs={num_outs}: expected >= {used} (levels from start_level={start_level})")
        self.in_channels = in_channels
        self.start_level = int(start_level)
        self.num_outs = num_outs
        self.out_channels: list[int] = [int(out_channels)] * num_outs
        self.lateral_convs = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels[start_level:])
        self.fpn_convs = nn.ModuleList(nn.Conv2d(out_channels, out_channels, 3, padding=1) for _ in range(used))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, feats: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Args:
            feats: one [BN, in_channels[l], h_l, w_l] map per input level (fine to coarse).

        Returns:
            ``num_outs`` maps [BN, out_channels, h, w]: the used levels' sizes, then each extra
            level ceil-halving the previous one.
        """
        if len(feats) != len(self.in_channels):
            raise ValueError(f"feats: expected {len(self.in_channels)} levels, got {len(feats)}")
        for l, (f, c) in enumerate(zip(feats, self.in_channels)):
            if f.dim() != 4 or f.shape[1] != c:
                raise ValueError(f"feats[{l}]: expected [BN, {c}, h, w], got shape {tuple(f.shape)}")
        laterals = [conv(feats[self.start_level + i]) for i, conv in enumerate(self.lateral_convs)]
        for i in range(len(laterals) - 1, 0, -1):
            laterals[i - 1] = laterals[i - 1] + F.interpolate(laterals[i], size=laterals[i - 1].shape[-2:], mode="nearest")
        outs = [conv(lat) for conv, lat in zip(self.fpn_convs, laterals)]
        while len(outs) < self.num_outs:
            outs.append(F.max_pool2d(outs[-1], kernel_size=1, stride=2))
        return outs
