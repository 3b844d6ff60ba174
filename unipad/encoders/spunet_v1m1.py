"""The paper's segmentation network: Pointcept's SpUNet-v1m1, as a LiDAR encoder and as the segmentation U-Net.

Source: Pointcept ``pointcept/models/sparse_unet/spconv_unet_v1m1_base.py`` (``SpUNetBase``, registered as
"SpUNet-v1m1"). Its defaults, kept here: stem SubM 5^3 to ``base_channels`` = 32; 4 down stages, each a
SparseConv3d kernel 2 / stride 2 (key ``spconv{s+1}``) + BN + ReLU, then ``layers`` = (2, 3, 4, 6) basic
blocks (key ``subm{s+1}``) at channels (32, 64, 128, 256); 4 up stages, deepest first, each a
SparseInverseConv3d kernel 2 undoing that down conv + BN + ReLU, the skip concatenated, then (2, 2, 2, 2)
basic blocks (key ``subm{s}``; the first one maps C_up + C_skip -> C_up with a 1^3 projection shortcut) at
channels (256, 128, 96, 96) from the deepest stage up; no conv biases; BatchNorm eps 1e-3, momentum 0.01.
Pointcept's final SubM 1^3 classifier is the task's point head here (``heads.segmentation.PointSegHead``).
Module and parameter names are Pointcept's (``conv_input``, ``down``, ``enc``, ``up``, ``dec``, ``blockN``,
``proj``), so its state dicts (spconv weight layout, as ``unipad.sparse``) load by name.

As in the official UniPAD / PonderV2 outdoor pre-training, the whole U-Net (down and up path) is the
encoder: ``SpUNetV1m1Encoder`` pools the U-Net's full-resolution output (and, with ``neck_scales`` > 1, the
next coarser decoder levels) by the mean into the unified grid, so pre-training trains every layer the
segmentation fine-tune uses, and the export part ``lidar_encoder`` is the whole U-Net. ``SpUNetV1m1UNet``
is the ``task.unet`` for it (the decoder is inside the encoder; ``seg_decoder`` exports empty).

Mask token: the encoder holds ``mtoken`` [1, in_channels], a learnable input feature (UniPAD's ``SpUNetBase``,
``projects/mmdet3d_plugin/models/pts_encoder/sparse_unet.py``, registers the same parameter; PonderV2's
``PonderOutdoor-v2`` writes its ``mtoken`` into the masked voxels' input features). When the LiDAR branch's mask
keeps the masked voxels (``mask=voxel_random``, ``keep_masked``) it hands their rows in (``token_rows``) and they
enter the stem with ``mtoken`` as their features, at their own sites; without it (fine-tuning, a dropping mask)
the token is unused. It is part of the state dict, so the ``lidar_encoder`` part carries it; weights without it
(Pointcept's, older exports) still hand off strictly (``handoff_optional_prefixes``: kept at its init).
Frames: coords (b, z, y, x) on the encoder's input grid (unified grid / ``input_stride``).
"""
from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence

import torch
from torch import nn

from unipad.encoders.lidar_voxelnet import set_bn_momentum
from unipad.encoders.spunet import SparseUNet
from unipad.geometry import VolumeGrid, Voxels
from unipad.sparse.backend import get_sparse_backend
from unipad.sparse.tensor import linear_keys, scatter_to_dense, unique_keys

# Pointcept SpUNetBase defaults (spconv_unet_v1m1_base.py): channels / layers split into the down half and the up half
POINTCEPT_BASE_CHANNELS = 32
POINTCEPT_CHANNELS = (32, 64, 128, 256, 256, 128, 96, 96)
POINTCEPT_LAYERS = (2, 3, 4, 6, 2, 2, 2, 2)


def check_neck_scales(neck_scales: int, num_stages: int, input_stride: Sequence[int]) -> None:
    """The neck's rule: 1..num_stages decoder levels, and level l (2^l input voxels per axis) must tile the
    unified voxel, i.e. 2^l divides every ``input_stride`` entry. Raises a one-line ValueError (``neck_scales=...``)."""
    if not 1 <= neck_scales <= num_stages:
        raise ValueError(f"neck_scales={neck_scales}: expected 1..{num_stages} (the number of stages)")
    bad = [l for l in range(neck_scales) if any(int(s) % 2**l for s in input_stride)]
    if bad:
        raise ValueError(f"neck_scales={neck_scales}: decoder level {bad[0]} ({2 ** bad[0]} input voxels per "
                         f"axis) does not divide input_stride={list(input_stride)}")


def _bn(channels: int) -> nn.BatchNorm1d:
    return nn.BatchNorm1d(channels, eps=1e-3, momentum=0.01)  # Pointcept's norm_fn


def _per_stage(value: int | Sequence[int], n: int, name: str, deepest_first: bool = False) -> list[int]:
    """An int for every stage, or a list of at least ``n``: a longer one loses its deepest stages (a preset with
    fewer ``channels`` makes a shallower U-Net of the same recipe)."""
    values = [int(value)] * n if isinstance(value, int) else [int(v) for v in value]
    if len(values) < n or min(values) < 0:
        raise ValueError(f"{name}={value}: expected an int >= 0 or >= {n} of them (one per stage)")
    return values[len(values) - n:] if deepest_first else values[:n]


class SpUNetBlock(nn.Module):
    """Pointcept's BasicBlock: SubM3-BN-ReLU-SubM3-BN + shortcut, ReLU; shortcut = identity or SubM 1^3 + BN.

    Args:
        ops: sparse backend.
        in_channels / out_channels: C_in, C_out (the 1^3 projection shortcut when they differ).
        indice_key: key of the site set (the two 3^3 convs share its kernel map).
    """

    def __init__(self, ops, in_channels: int, out_channels: int, indice_key: str):
        super().__init__()
        self.ops = ops
        self.proj = None if in_channels == out_channels else ops.sequential(ops.subm(in_channels, out_channels, 1),
                                                                            _bn(out_channels))
        self.conv1 = ops.subm(in_channels, out_channels, 3, indice_key=indice_key)
        self.bn1 = _bn(out_channels)
        self.conv2 = ops.subm(out_channels, out_channels, 3, indice_key=indice_key)
        self.bn2 = _bn(out_channels)

    def forward(self, x):
        """Sparse tensor [V, C_in] -> same sites [V, C_out]."""
        ops = self.ops
        shortcut = ops.features(x if self.proj is None else self.proj(x))
        out = self.conv1(x)
        out = ops.replace_features(out, torch.relu(self.bn1(ops.features(out))))
        out = self.conv2(out)
        return ops.replace_features(out, torch.relu(self.bn2(ops.features(out)) + shortcut))


def _init_weights(m: nn.Module) -> None:
    """Pointcept's ``SpUNetBase._init_weights``: SubM convs and Linears ~ trunc-normal(std 0.02), zero bias
    (the strided and inverse convs keep their default init, as there); BN weight 1, bias 0."""
    if isinstance(m, nn.Linear) or type(m).__name__ == "SubMConv3d":
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.BatchNorm1d):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


def _blocks(ops, c_in: int, c_out: int, n: int, key: str) -> nn.Sequential:
    """``n`` blocks named block0.. (Pointcept's names); the first maps c_in -> c_out."""
    return nn.Sequential(OrderedDict(
        (f"block{i}", SpUNetBlock(ops, c_in if i == 0 else c_out, c_out, key)) for i in range(n)))


class SpUNetV1m1Encoder(nn.Module):
    """SpUNet-v1m1 (stem, down and up path) + a mean-pooling neck onto the unified grid.

    Args:
        pc_range: (x0, y0, z0, x1, y1, z1) metres, LiDAR frame.
        voxel_size: (dx, dy, dz) metres of the UNIFIED output voxel.
        input_stride: input voxels per unified voxel in (x, y, z) (any positive ints; the U-Net pads the
            input grid to a multiple of 2^stages per axis, so no site is lost at a stride-2 conv).
        in_channels: F, per-voxel input features.
        base_channels: stem width (Pointcept 32).
        channels: down-stage widths, one per stage (Pointcept (32, 64, 128, 256)); their number sets the stages.
        blocks_per_stage: basic blocks per down stage, an int for all (Pointcept (2, 3, 4, 6)).
        decoder_channels: up-stage widths, deepest stage first (Pointcept (256, 128, 96, 96)); None = the
            widths of the levels they return to (channels reversed, the last = base_channels).
        decoder_blocks: basic blocks per up stage, deepest first, an int for all (Pointcept (2, 2, 2, 2)).
            The three lists may be longer than ``channels``: the deepest stages' entries are dropped (the LiDAR
            presets give fewer ``channels``; ``preset=test``: 2 stages).
        out_channels: C of the output volume.
        neck_scales: how many decoder levels, from the finest (the U-Net output), are mean-pooled into the
            unified grid, projected to ``out_channels`` and summed (1 = the output only, as the official);
            decoder level l (2^l input voxels per axis) needs 2^l to divide ``input_stride``.
        backend: sparse conv backend, "auto" | "torch" | "spconv".
        bn_momentum: momentum of every BatchNorm (Pointcept 0.01).
    """

    def __init__(
        self,
        pc_range: Sequence[float],
        voxel_size: Sequence[float],
        input_stride: Sequence[int] = (8, 8, 8),
        in_channels: int = 4,
        base_channels: int = POINTCEPT_BASE_CHANNELS,
        channels: Sequence[int] = POINTCEPT_CHANNELS[:4],
        blocks_per_stage: int | Sequence[int] = POINTCEPT_LAYERS[:4],
        decoder_channels: Sequence[int] | None = POINTCEPT_CHANNELS[4:],
        decoder_blocks: int | Sequence[int] = POINTCEPT_LAYERS[4:],
        out_channels: int = 96,
        neck_scales: int = 1,
        backend: str = "auto",
        bn_momentum: float = 0.01,
    ):
        super().__init__()
        input_stride = [int(s) for s in input_stride]
        if len(input_stride) != 3 or min(input_stride) < 1:
            raise ValueError(f"input_stride={input_stride}: expected 3 positive ints (x, y, z)")
        channels = [int(c) for c in channels]
        if not channels or min(channels) <= 0 or base_channels <= 0:
            raise ValueError(f"channels={channels}, base_channels={base_channels}: expected positive ints")
        n = len(channels)
        skip_channels = [int(base_channels), *channels[:-1]]  # level l's width, l = 0 (stem) .. n-1
        if decoder_channels is None:
            decoder_channels = skip_channels[::-1]
        decoder_channels = _per_stage(list(decoder_channels), n, "decoder_channels", deepest_first=True)
        if min(decoder_channels) <= 0:
            raise ValueError(f"decoder_channels={decoder_channels}: expected positive ints")
        layers = _per_stage(blocks_per_stage, n, "blocks_per_stage")
        # [s]: up stage s (level s+1 -> s)
        dec_layers = _per_stage(decoder_blocks, n, "decoder_blocks", deepest_first=True)[::-1]
        if 0 in dec_layers:
            raise ValueError(f"decoder_blocks={decoder_blocks}: expected >= 1 (the first block fuses the skip)")
        check_neck_scales(neck_scales, n, input_stride)
        self.grid = VolumeGrid(pc_range, voxel_size)
        self.input_grid = self.grid.scaled(input_stride)
        self.input_stride = tuple(input_stride)
        self.out_channels = int(out_channels)
        self.num_stages = n
        self.ops = ops = get_sparse_backend(backend)

        self.conv_input = ops.sequential(ops.subm(in_channels, base_channels, 5, indice_key="stem"),
                                         _bn(base_channels), nn.ReLU())
        self.down, self.enc, self.up, self.dec = (nn.ModuleList() for _ in range(4))
        # Pointcept's order: stage s holds down[s]/enc[s] and the up stage back to level s, up[s]/dec[s]
        dec_out = decoder_channels[::-1]  # dec_out[s]: width of up stage s (level s+1 -> level s)
        for s in range(n):
            self.down.append(ops.sequential(ops.conv(skip_channels[s], channels[s], 2, 2, 0, indice_key=f"spconv{s + 1}"),
                                            _bn(channels[s]), nn.ReLU()))
            self.enc.append(_blocks(ops, channels[s], channels[s], layers[s], f"subm{s + 1}"))
            c_from = channels[s] if s == n - 1 else dec_out[s + 1]
            self.up.append(ops.sequential(ops.inverse(c_from, dec_out[s], 2, indice_key=f"spconv{s + 1}"),
                                          _bn(dec_out[s]), nn.ReLU()))
            self.dec.append(_blocks(ops, dec_out[s] + skip_channels[s], dec_out[s], dec_layers[s], f"subm{s}"))
        self.unet_channels = dec_out[0]
        self.neck = nn.ModuleList(nn.Linear(dec_out[l], out_channels, bias=False) for l in range(neck_scales))
        self.neck_bn = _bn(out_channels)
        self.apply(_init_weights)
        set_bn_momentum(self, bn_momentum)
        # the mask token: UniPAD's SpUNetBase ``mtoken`` (trunc-normal, std 0.02, clipped to +-0.02)
        self.mtoken = nn.Parameter(torch.zeros(1, in_channels))
        nn.init.trunc_normal_(self.mtoken, std=0.02, a=-0.02, b=0.02)

    # weights without the token (Pointcept's, exports before it) hand off strictly: it is kept at its init
    handoff_optional_prefixes: tuple[str, ...] = ("mtoken",)

    @property
    def stem(self):
        # the task file's default task.unet (SparseUNet) reads the encoder's stem first: answer it with the fix
        raise ValueError("task.unet: encoder=spunet_v1m1 holds its own decoder; fine-tune it with "
                         "experiment=segmentation_lidar_spunet (task.unet = spunet_v1m1.SpUNetV1m1UNet)")

    def forward_levels(self, voxels: Voxels, token_rows: torch.Tensor | None = None) -> list:
        """The U-Net: decoder outputs, finest first.

        Args:
            voxels: coords [V, 4] (b, z, y, x) on ``input_grid``, features [V, in_channels].
            token_rows: [V] bool, True = a masked voxel: its features are replaced by ``mtoken`` (its site stays);
                None = no substitution (fine-tuning, or a mask that dropped the masked voxels).

        Returns:
            ``num_stages`` sparse tensors (the backend's type); entry l is decoder level l, with 2^l input voxels
            per axis and [V_l, decoder width] features; entry 0 is on the input voxels, in the row order of ``voxels``.
        """
        if tuple(voxels.spatial_shape) != self.input_grid.shape_zyx:
            raise ValueError(
                f"voxels.spatial_shape={list(voxels.spatial_shape)}: expected the input grid "
                f"(Z, Y, X) = {list(self.input_grid.shape_zyx)} (voxelize with encoder.input_grid)"
            )
        features = voxels.features
        if token_rows is not None:
            if token_rows.dtype != torch.bool or tuple(token_rows.shape) != (features.shape[0],):
                raise ValueError(f"token_rows: expected a [{features.shape[0]}] bool tensor (one per voxel), got "
                                 f"{token_rows.dtype} {list(token_rows.shape)}")
            features = torch.where(token_rows[:, None], self.mtoken.to(features.dtype), features)
        step = 2**self.num_stages  # pad the grid so every stride-2 conv keeps all sites
        padded = tuple(step * math.ceil(d / step) for d in voxels.spatial_shape)
        x = self.conv_input(self.ops.from_voxels(Voxels(features, voxels.coords, padded, voxels.batch_size)))
        skips = [x]
        for down, enc in zip(self.down, self.enc):
            x = enc(down(x))
            skips.append(x)
        x = skips.pop()
        outs = []
        for s in reversed(range(self.num_stages)):
            x = self.up[s](x)
            x = self.ops.replace_features(x, torch.cat([self.ops.features(x), self.ops.features(skips.pop())], 1))
            x = self.dec[s](x)
            outs.append(x)
        return outs[::-1]

    def forward_unet(self, voxels: Voxels) -> torch.Tensor:
        """Voxels on ``input_grid`` -> the U-Net's output features [V, unet_channels], same rows."""
        return self.ops.features(self.forward_levels(voxels)[0])

    def forward(self, voxels: Voxels, token_rows: torch.Tensor | None = None) -> torch.Tensor:
        """Encode voxels of ``input_grid`` into [B, out_channels, Z, Y, X] on the unified grid (zero where empty).

        Each of the ``neck_scales`` finest decoder levels is averaged over every unified voxel, projected, and the
        levels summed on the union of their sites; then BN + ReLU on those sites. ``token_rows``: as
        ``forward_levels`` (the LiDAR branch's masked voxels, kept).
        """
        ops = self.ops
        levels = self.forward_levels(voxels, token_rows)
        unified = self.grid.shape_zyx
        B = int(voxels.batch_size)
        cells = B * math.prod(unified)
        keys, feats = [], []
        for l, proj in enumerate(self.neck):
            coords = ops.coords(levels[l]).long().clone()
            for axis, s in zip((3, 2, 1), self.input_stride):  # (x, y, z) strides onto (b, z, y, x) columns
                coords[:, axis] = coords[:, axis] * 2**l // s
            uniq, inverse = unique_keys(linear_keys(coords, unified), cells)
            f = ops.features(levels[l])
            mean = f.new_zeros(uniq.numel(), f.shape[1]).index_add_(0, inverse, f)
            mean = mean / torch.bincount(inverse, minlength=uniq.numel()).clamp_min(1)[:, None].to(f.dtype)
            keys.append(uniq)
            feats.append(proj(mean))
        uniq, inverse = unique_keys(torch.cat(keys), cells)
        summed = feats[0].new_zeros(uniq.numel(), self.out_channels).index_add_(0, inverse, torch.cat(feats))
        return scatter_to_dense(torch.relu(self.neck_bn(summed)), uniq, B, unified)


class SpUNetV1m1UNet(SparseUNet):
    """``task.unet`` for ``encoder=spunet_v1m1``: the encoder's own U-Net, per input voxel.

    The SpUNet-v1m1 up path lives in the encoder (it is pre-trained with it), so the segmentation U-Net adds no
    layers: ``decoder`` is empty (export part ``seg_decoder`` = {}), and ``SegmentationTask``'s ``lidar_encoder``
    hand-off fills every U-Net weight.

    Args:
        encoder: a ``SpUNetV1m1Encoder`` (the LiDAR branch's encoder).
        decoder_channels / decoder_blocks: must be None (the task file's SparseUNet keys; set them on the encoder).
    """

    def __init__(self, encoder: SpUNetV1m1Encoder, decoder_channels: Sequence[int] | None = None,
                 decoder_blocks: int | None = None):
        nn.Module.__init__(self)  # not SparseUNet's: no decoder of its own
        if not isinstance(encoder, SpUNetV1m1Encoder):
            msg = f"task.unet: SpUNetV1m1UNet needs encoder=spunet_v1m1, got {type(encoder).__name__}"
            raise ValueError(msg)  # noqa: TRY004 - bad config values are ValueErrors in this project
        for key, value in (("decoder_channels", decoder_channels), ("decoder_blocks", decoder_blocks)):
            if value is not None:
                raise ValueError(f"task.unet.{key}={value}: expected null (SpUNet-v1m1's decoder is part of the "
                                 f"encoder: set encoder.{key})")
        self.encoder = encoder
        self.decoder = nn.Module()

    @property
    def out_channels(self) -> int:
        return self.encoder.unet_channels

    def forward(self, voxels: Voxels) -> torch.Tensor:
        """Voxels on ``input_grid`` (coords [V, 4], features [V, F]) -> features [V, out_channels], same rows."""
        return self.encoder.forward_unet(voxels)
