"""FPN whose extra coarser levels are stride-2 3x3 convs on its last output (mmdet ``add_extra_convs="on_output"``).

The official vs0.1 camera pipeline's image neck (``img_neck`` of uvtr_cam_vs0.1_pretrain.py and
abl_uvtr_cam_vs0.1_finetune.py: ``FPN(in_channels=[96, 192, 384, 768], out_channels=128, start_level=1,
add_extra_convs="on_output", num_outs=4, relu_before_extra_convs=True)``): the top-down pyramid of
``unipad.encoders.fpn.FPN`` over the used levels, then per extra level

    out[k] = conv_k(out[k-1])            for the first extra level
    out[k] = conv_k(relu(out[k-1]))      for later ones when ``relu_before_extra_convs``

(mmdet's order: no ReLU before the first). The extra convs are appended to ``fpn_convs``, as mmdet stores them,
so ``fpn_convs.<used + i>`` names the same tensor as the official ``img_neck.fpn_convs.<used + i>.conv``.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from unipad.encoders.fpn import FPN


class FPNExtraConvs(FPN):
    """``FPN`` with learned extra levels.

    Args:
        in_channels, out_channels, num_outs, start_level: as ``FPN``; ``num_outs`` minus the used levels
            (``len(in_channels) - start_level``) extra levels are made by convs (at least one).
        relu_before_extra_convs: ReLU on the input of every extra conv after the first (mmdet semantics).
    """

    def __init__(
        self,
        in_channels: Sequence[int],
        out_channels: int = 256,
        num_outs: int | None = None,
        start_level: int = 0,
        relu_before_extra_convs: bool = True,
    ):
        super().__init__(in_channels, out_channels, num_outs, start_level)
        self.used = len(self.in_channels) - self.start_level
        if self.num_outs <= self.used:
            raise ValueError(f"fpn.num_outs={self.num_outs}: expected more than the {self.used} levels used "
                             f"(extra conv levels; fpn=default has none)")
        self.relu_before_extra_convs = bool(relu_before_extra_convs)
        for _ in range(self.num_outs - self.used):
            conv = nn.Conv2d(out_channels, out_channels, 3, stride=2, padding=1)
            nn.init.xavier_uniform_(conv.weight)
            nn.init.zeros_(conv.bias)
            self.fpn_convs.append(conv)

    def forward(self, feats: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Args:
            feats: one [BN, in_channels[l], h_l, w_l] map per input level (fine to coarse).

        Returns:
            ``num_outs`` maps [BN, out_channels, h, w]: the used levels' sizes, then each extra level
            ceil-halving the previous one (3x3 stride-2 conv, padding 1).
        """
        outs = super().forward(feats)[: self.used]  # the base's pooled extra levels are replaced
        for i, conv in enumerate(self.fpn_convs[self.used:]):
            x = outs[-1]
            outs.append(conv(F.relu(x) if i > 0 and self.relu_before_extra_convs else x))
        return outs
