"""A BEVDepth-style depth net with atrous spatial pyramid pooling (the paper's camera depth head).

Per camera view, from one feature map [BN, C_in, h, w]:

    x       = ReLU(BN(conv3x3(feature)))                   reduce to the mid width
    context = conv1x1(x)                                   C context channels
    depth   = conv1x1(ASPP(BasicBlock^k(x)))               D depth-bin logits

or, with ``context_from="input_proj"`` (the official model: ``UVTRSSL.input_proj`` feeds both the
view transform's features and its ``DepthNet``):

    context = conv1x1(feature)                             C context channels (with bias)
    x       = ReLU(BN(conv3x3(context)))                   the depth branch starts from the context
    depth   = conv1x1(ASPP(BasicBlock^k(x)))

``ASPP`` runs parallel branches on the same input: a 1x1 conv (rate 1), 3x3 convs dilated by
each further rate (BEVDepth: 6, 12, 18; a 3x3 tap then reaches ``rate`` pixels away) and a
global-average-pooling branch broadcast back to every pixel; the branches are concatenated and
fused by a 1x1 conv back to the input width (+ BN, ReLU, dropout). The official camera
pre-training uses it without deformable convs, with 96 ASPP mid channels.

Deviation, stated: the pooled branch has no BatchNorm (a 1x1 map of one view would make
training-mode BN fail on batches of one view); it is a biased 1x1 conv + ReLU instead.

The output follows the LSS depth-net contract of ``unipad.view_transforms.lss``: one tensor
[BN, D + C, h, w], the D depth logits first, then the C context channels.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

CONTEXT_SOURCES = ("reduce", "input_proj")


def conv_bn_relu(cin: int, cout: int, kernel: int, dilation: int = 1) -> nn.Sequential:
    """Conv2d (no bias, 'same' padding for odd kernels) + BatchNorm2d + ReLU."""
    pad = dilation * (kernel // 2)
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, padding=pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """ResNet basic block at constant width: ReLU(x + BN(conv3x3(ReLU(BN(conv3x3(x))))))."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = conv_bn_relu(channels, channels, 3)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [BN, C, h, w] -> [BN, C, h, w]."""
        return F.relu(x + self.bn2(self.conv2(self.conv1(x))))


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling on [BN, C, h, w] (same shape out).

    Args:
        channels: input and output width C.
        mid_channels: width of every branch.
        rates: one branch per rate: rate 1 is a 1x1 conv, a rate r > 1 a 3x3 conv dilated by r.
        global_pool: add the image-level branch (average over the map, broadcast back).
        dropout: dropout probability after the fusing 1x1 conv (BEVDepth: 0.5).
    """

    def __init__(
        self,
        channels: int,
        mid_channels: int,
        rates: Sequence[int] = (1, 6, 12, 18),
        global_pool: bool = True,
        dropout: float = 0.5,
    ):
        super().__init__()
        rates = [int(r) for r in rates]
        if not rates or min(rates) < 1:
            raise ValueError(f"rates={rates}: expected a non-empty list of dilation rates >= 1")
        if channels <= 0 or mid_channels <= 0:
            raise ValueError(f"channels={channels}, mid_channels={mid_channels}: expected positive ints")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout={dropout}: expected a value in [0, 1)")
        self.rates = rates
        self.branches = nn.ModuleList(
            conv_bn_relu(channels, mid_channels, 1 if r == 1 else 3, dilation=r) for r in rates
        )
        self.pool = (
            nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(channels, mid_channels, 1), nn.ReLU(inplace=True))
            if global_pool
            else None
        )
        n = len(rates) + (1 if global_pool else 0)
        self.fuse = conv_bn_relu(n * mid_channels, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [BN, C, h, w] -> [BN, C, h, w]."""
        outs = [b(x) for b in self.branches]
        if self.pool is not None:
            outs.append(self.pool(x).expand(-1, -1, *x.shape[-2:]))
        return self.dropout(self.fuse(torch.cat(outs, dim=1)))


class ASPPDepthNet(nn.Module):
    """Depth logits and context features of one feature level (see the module docstring).

    Built by the LSS view transform as ``depth_net(in_channels=..., depth_channels=D,
    context_channels=C)`` (Hydra ``_partial_: true`` fills the rest).

    Args:
        in_channels: C_in of the lifted feature map.
        depth_channels: D, number of depth bins.
        context_channels: C, context (= volume) channels.
        mid_channels: width of the reduce conv and the residual blocks (default: in_channels).
        aspp_mid_channels: width of each ASPP branch (paper: 96).
        num_blocks: residual BasicBlocks before the ASPP (BEVDepth: 3).
        rates: ASPP dilation rates (BEVDepth: 1, 6, 12, 18).
        global_pool: ASPP image-level branch.
        dropout: ASPP dropout.
        context_from: "reduce" (default): context = 1x1 conv of the reduce conv's output; "input_proj"
            (official): context = a 1x1 input projection of the feature, which the reduce conv then takes.
    """

    def __init__(
        self,
        in_channels: int,
        depth_channels: int,
        context_channels: int,
        mid_channels: int | None = None,
        aspp_mid_channels: int = 96,
        num_blocks: int = 3,
        rates: Sequence[int] = (1, 6, 12, 18),
        global_pool: bool = True,
        dropout: float = 0.5,
        context_from: str = "reduce",
    ):
        super().__init__()
        if context_from not in CONTEXT_SOURCES:
            raise ValueError(f"context_from={context_from!r}: expected one of {CONTEXT_SOURCES}")
        mid = int(mid_channels or in_channels)
        if min(in_channels, depth_channels, context_channels, mid) <= 0:
            raise ValueError(
                f"ASPPDepthNet: expected positive channel counts, got in={in_channels}, depth={depth_channels}, "
                f"context={context_channels}, mid={mid}"
            )
        if num_blocks < 0:
            raise ValueError(f"num_blocks={num_blocks}: expected >= 0")
        self.depth_channels, self.context_channels = int(depth_channels), int(context_channels)
        self.context_from = context_from
        if context_from == "input_proj":
            self.input_proj = nn.Conv2d(in_channels, context_channels, 1)
            self.reduce = conv_bn_relu(context_channels, mid, 3)
        else:
            self.reduce = conv_bn_relu(in_channels, mid, 3)
            self.context = nn.Conv2d(mid, context_channels, 1)
        self.depth = nn.Sequential(
            *(BasicBlock(mid) for _ in range(num_blocks)),
            ASPP(mid, int(aspp_mid_channels), rates, global_pool, dropout),
            nn.Conv2d(mid, depth_channels, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [BN, C_in, h, w] -> [BN, D + C, h, w]: depth logits, then context."""
        if x.dim() != 4:
            raise ValueError(f"ASPPDepthNet: expected [BN, C_in, h, w], got {list(x.shape)}")
        if self.context_from == "input_proj":
            context = self.input_proj(x)
            return torch.cat([self.depth(self.reduce(context)), context], dim=1)
        r = self.reduce(x)
        return torch.cat([self.depth(r), self.context(r)], dim=1)
