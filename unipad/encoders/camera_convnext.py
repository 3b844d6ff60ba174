"""ConvNeXt V1 image backbone with SparK-style masking (UniPAD's MaskConvNeXt).

Architecture (Liu et al. 2022): stem = 4x4 stride-4 conv + LayerNorm; four stages of
blocks ``x + drop_path(layer_scale * Linear(GELU(Linear_4x(LN(dwconv7x7(x))))))``; between
stages LayerNorm + 2x2 stride-2 conv. Stage i has stride 4 * 2^i. Each returned stage gets
its own output LayerNorm (``out_norms``, as in the official detection backbone's
``norm{i}``). LayerNorm eps 1e-6 everywhere.

Masking: ``forward(images, visible)`` with a patch mask at stride 32 (see
``unipad.masking.image_patches``): the pixels of masked patches are zeroed, every stem /
downsampling conv and norm output and every block's residual branch is re-multiplied by
the mask at its resolution, so the residual stream is exactly zero at masked positions at
every layer and visible outputs do not depend on masked pixels at all. (Inside a block the
ops after the depthwise conv act per position, so one re-mask per branch equals SparK's
layer-by-layer re-masking exactly.)

Sizes (paper / official): T depths [3,3,9,3] dims [96,192,384,768]; S [3,3,27,3] same dims;
B [3,3,27,3] [128,256,512,1024]; L [3,3,27,3] [192,384,768,1536].

External weights (``weights=path``): ImageNet-style checkpoints in the official
facebookresearch naming (``downsample_layers.*``, ``stages.*.gamma``, ``norm{i}``), a raw
state dict or wrapped in ``{"model": sd}`` / ``{"state_dict": sd}``, with optional
``module.`` / ``backbone.`` / ``img_backbone.`` prefixes. The classifier's ``norm.*`` and
``head.*`` have no counterpart here and are reported as unexpected.
"""
from __future__ import annotations

import logging
import math
import os
import pickle
import re
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from unipad.checkpoint import LoadReport
from unipad.encoders.masked_layers import (
    MaskedConv2d,
    MaskedLayerNorm,
    MaskedLayerNorm2d,
    MaskedSequential,
    apply_mask,
)
from unipad.masking.image_patches import mask_to_pixels, upsample_mask

log = logging.getLogger("unipad")

MASK_STRIDE = 32  # the deepest stride: the patch mask's grid
LN_EPS = 1e-6


def drop_path(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Stochastic depth: zero the whole residual branch of a sample with probability p
    (scaled by 1 / (1 - p) otherwise). Identity when not training or p == 0."""
    if p == 0.0 or not training:
        return x
    keep = torch.rand((x.shape[0],) + (1,) * (x.dim() - 1), dtype=x.dtype, device=x.device) >= p
    return x * keep.to(x.dtype) / (1.0 - p)


class ConvNeXtBlock(nn.Module):
    """One ConvNeXt V1 block on [BN, C, h, w] (same shape out).

    Args:
        dim: C.
        drop_path: stochastic-depth probability of this block.
        layer_scale_init: initial value of the per-channel layer scale (<= 0: no layer scale).
    """

    def __init__(self, dim: int, drop_path: float = 0.0, layer_scale_init: float = 1e-6):
        super().__init__()
        self.dwconv = MaskedConv2d(dim, dim, kernel_size=7, padding=3, groups=dim)
        self.norm = MaskedLayerNorm(dim, eps=LN_EPS)  # channels-last
        self.pwconv1 = nn.Linear(dim, 4 * dim)
        self.act = nn.GELU()
        self.pwconv2 = nn.Linear(4 * dim, dim)
        self.layer_scale = nn.Parameter(torch.full((dim,), float(layer_scale_init))) if layer_scale_init > 0 else None
        self.drop_path = float(drop_path)

    def forward(self, x: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:
        """x [BN, C, h, w] (zero where masked), visible [BN, 1, h, w] bool or None."""
        # Everything after the depthwise conv acts per position, so one re-mask at the end of
        # the branch gives exactly the same result as re-masking after the conv and the norm
        # too (SparK's literal layer-by-layer form), at a third of the mask multiplications.
        y = self.dwconv(x).permute(0, 2, 3, 1)  # [BN, h, w, C]
        y = self.norm(y)
        y = self.pwconv2(self.act(self.pwconv1(y)))
        if self.layer_scale is not None:
            y = y * self.layer_scale
        y = apply_mask(y.permute(0, 3, 1, 2), visible)
        return x + drop_path(y, self.drop_path, self.training)


class Downsample(nn.Module):
    """LayerNorm (channels-first) then 2x2 stride-2 conv between stages."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.norm = MaskedLayerNorm2d(in_dim, eps=LN_EPS)
        self.conv = MaskedConv2d(in_dim, out_dim, kernel_size=2, stride=2)

    def forward(self, x: torch.Tensor, visible_in: torch.Tensor | None, visible_out: torch.Tensor | None) -> torch.Tensor:
        return self.conv(self.norm(x, visible_in), visible_out)


class ConvNeXt(nn.Module):
    """ConvNeXt V1 backbone returning multi-scale features, mask-aware.

    Args:
        depths: blocks per stage (4 stages).
        dims: channels per stage.
        drop_path_rate: stochastic depth of the last block (linear from 0 over all blocks).
        layer_scale_init: initial layer-scale value (official 1e-6; <= 0 disables it).
        out_indices: stages to return (each gets an output LayerNorm), ascending in 0..3.
        frozen_stages: freeze the stem, downsampling layers and stages 0..k (-1: nothing).
            Frozen parts get requires_grad=False and stay in eval mode (no drop path there).
        weights: optional path of ImageNet-style ConvNeXt weights (official key naming).
        weights_strict: fail when ``weights`` lacks keys of this model or has shape mismatches
            (otherwise they keep their initialisation; the report is logged either way).
    """

    def __init__(
        self,
        depths: Sequence[int],
        dims: Sequence[int],
        drop_path_rate: float = 0.0,
        layer_scale_init: float = 1e-6,
        out_indices: Sequence[int] = (0, 1, 2, 3),
        frozen_stages: int = -1,
        weights: str | None = None,
        weights_strict: bool = False,
    ):
        super().__init__()
        depths, dims = [int(d) for d in depths], [int(c) for c in dims]
        if len(depths) != 4 or min(depths) < 0:
            raise ValueError(f"depths={depths}: expected 4 non-negative ints")
        if len(dims) != 4 or min(dims) <= 0:
            raise ValueError(f"dims={dims}: expected 4 positive ints")
        out_indices = [int(i) for i in out_indices]
        if not out_indices or sorted(set(out_indices)) != out_indices or not all(0 <= i < 4 for i in out_indices):
            raise ValueError(f"out_indices={out_indices}: expected distinct ascending stage indices in 0..3")
        if not -1 <= frozen_stages <= 3:
            raise ValueError(f"frozen_stages={frozen_stages}: expected -1..3")
        if not 0.0 <= drop_path_rate < 1.0:
            raise ValueError(f"drop_path_rate={drop_path_rate}: expected a value in [0, 1)")
        self.depths, self.dims = depths, dims
        self.out_indices = out_indices
        self.frozen_stages = int(frozen_stages)
        self.out_channels: list[int] = [dims[i] for i in out_indices]
        self.strides: list[int] = [4 * 2**i for i in out_indices]

        self.stem = MaskedSequential(
            MaskedConv2d(3, dims[0], kernel_size=4, stride=4), MaskedLayerNorm2d(dims[0], eps=LN_EPS)
        )
        self.downsamples = nn.ModuleList(Downsample(dims[i], dims[i + 1]) for i in range(3))
        n_blocks = sum(depths)
        rates = [drop_path_rate * j / max(n_blocks - 1, 1) for j in range(n_blocks)]  # = torch.linspace
        self.stages = nn.ModuleList()
        start = 0
        for i in range(4):
            blocks = [ConvNeXtBlock(dims[i], rates[start + j], layer_scale_init) for j in range(depths[i])]
            self.stages.append(nn.ModuleList(blocks))
            start += depths[i]
        self.out_norms = nn.ModuleDict({str(i): MaskedLayerNorm2d(dims[i], eps=LN_EPS) for i in out_indices})
        self.apply(_init_weights)

        if weights is not None:
            report = load_convnext_weights(self, weights, strict=weights_strict)
            log.info("ConvNeXt weights %s:\n%s", weights, report.summary())
        elif self.frozen_stages >= 0:
            # freezing random weights is almost never wanted (a fine-tune's hand-off may still load them)
            log.warning(
                "ConvNeXt: frozen_stages=%d but no encoder.weights loaded: the stem and stages 0..%d are frozen "
                "at their random initialisation unless a pre-trained hand-off loads them",
                self.frozen_stages, self.frozen_stages,
            )
        self._freeze()

    def _frozen_modules(self) -> list[nn.Module]:
        if self.frozen_stages < 0:
            return []
        mods: list[nn.Module] = [self.stem]
        for i in range(self.frozen_stages + 1):
            if i > 0:
                mods.append(self.downsamples[i - 1])
            mods.append(self.stages[i])
        return mods

    def _freeze(self) -> None:
        for m in self._frozen_modules():
            m.eval()
            for p in m.parameters():
                p.requires_grad_(False)

    def train(self, mode: bool = True) -> ConvNeXt:
        super().train(mode)
        for m in self._frozen_modules():
            m.eval()
        return self

    def forward(self, images: torch.Tensor, visible: torch.Tensor | None = None) -> list[torch.Tensor]:
        """Multi-scale features of (masked) images.

        Args:
            images: [BN, 3, H, W] normalised images.
            visible: [BN, 1, ceil(H/32), ceil(W/32)] bool patch mask (True = visible), or None.

        Returns:
            One [BN, dims[i], h_i, w_i] map per ``out_indices`` entry, stride 4 * 2^i
            (h_0 = floor(H / 4), h_{i+1} = floor(h_i / 2)); exactly zero at masked positions.
        """
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected [BN, 3, H, W], got shape {tuple(images.shape)}")
        BN, _, H, W = images.shape
        if visible is not None:
            expected = (BN, 1, math.ceil(H / MASK_STRIDE), math.ceil(W / MASK_STRIDE))
            if tuple(visible.shape) != expected or visible.dtype != torch.bool:
                raise ValueError(
                    f"visible: expected bool {list(expected)} (patch mask at stride {MASK_STRIDE}), "
                    f"got {visible.dtype} {list(visible.shape)}"
                )
            images = apply_mask(images, mask_to_pixels(visible, (H, W), MASK_STRIDE))

        def level_mask(x_hw: Sequence[int], stage: int) -> torch.Tensor | None:
            if visible is None:
                return None
            return upsample_mask(visible, x_hw, MASK_STRIDE // (4 * 2**stage))

        h, w = H // 4, W // 4
        vis = level_mask((h, w), 0)
        x = self.stem(images, vis)
        outs: list[torch.Tensor] = []
        for i in range(4):
            if i > 0:
                h, w = h // 2, w // 2
                vis_next = level_mask((h, w), i)
                x = self.downsamples[i - 1](x, vis, vis_next)
                vis = vis_next
            for block in self.stages[i]:
                x = block(x, vis)
            if i in self.out_indices:
                outs.append(self.out_norms[str(i)](x, vis))
            if i == self.out_indices[-1]:
                break  # later stages are not needed
        return outs


def _init_weights(m: nn.Module) -> None:
    """Official init: truncated normal (std 0.02) for conv / linear weights, zero biases."""
    if isinstance(m, (nn.Conv2d, nn.Linear)):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


# --- external weights -------------------------------------------------------------------

_PREFIXES = ("module.", "img_backbone.", "backbone.")
_OFFICIAL_RULES: list[tuple[re.Pattern[str], str]] = [
    (re.compile(r"^downsample_layers\.0\.0\.(.+)$"), r"stem.0.\1"),
    (re.compile(r"^downsample_layers\.0\.1\.(.+)$"), r"stem.1.\1"),
    (re.compile(r"^downsample_layers\.([1-3])\.0\.(.+)$"), "downsamples.{i}.norm.\\2"),
    (re.compile(r"^downsample_layers\.([1-3])\.1\.(.+)$"), "downsamples.{i}.conv.\\2"),
    (re.compile(r"^stages\.(\d+)\.(\d+)\.gamma$"), r"stages.\1.\2.layer_scale"),
    (re.compile(r"^stages\.(\d+)\.(\d+)\.(.+)$"), r"stages.\1.\2.\3"),
    (re.compile(r"^norm([0-3])\.(.+)$"), r"out_norms.\1.\2"),
]


def official_to_unipad_key(key: str) -> str | None:
    """Map one official ConvNeXt key to this module's name (None: no counterpart,
    e.g. the classifier's ``norm.*`` / ``head.*``)."""
    for pattern, repl in _OFFICIAL_RULES:
        m = pattern.match(key)
        if m:
            if "{i}" in repl:  # downsample_layers.k (k >= 1) -> downsamples.(k - 1)
                repl = repl.replace("{i}", str(int(m.group(1)) - 1))
            return m.expand(repl)
    return None


def unipad_to_official_key(key: str) -> str:
    """Inverse of ``official_to_unipad_key`` (for writing / testing official-style files)."""
    rules = [
        (r"^stem\.0\.(.+)$", lambda m: f"downsample_layers.0.0.{m[1]}"),
        (r"^stem\.1\.(.+)$", lambda m: f"downsample_layers.0.1.{m[1]}"),
        (r"^downsamples\.(\d)\.norm\.(.+)$", lambda m: f"downsample_layers.{int(m[1]) + 1}.0.{m[2]}"),
        (r"^downsamples\.(\d)\.conv\.(.+)$", lambda m: f"downsample_layers.{int(m[1]) + 1}.1.{m[2]}"),
        (r"^stages\.(\d+)\.(\d+)\.layer_scale$", lambda m: f"stages.{m[1]}.{m[2]}.gamma"),
        (r"^out_norms\.(\d)\.(.+)$", lambda m: f"norm{m[1]}.{m[2]}"),
    ]
    for pattern, fn in rules:
        m = re.match(pattern, key)
        if m:
            return fn(m)
    return key  # stages.i.j.{dwconv,norm,pwconv1,pwconv2}.* are named alike


def _unwrap_state_dict(obj: object, path: Path) -> dict[str, torch.Tensor]:
    if isinstance(obj, dict):
        for key in ("model", "state_dict"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in obj.items()):
        raise ValueError(f"weights={path}: expected a state dict (or {{'model': sd}} / {{'state_dict': sd}})")
    out = {}
    for k, v in obj.items():
        changed = True
        while changed:  # strip stacked prefixes, e.g. "module.backbone."
            changed = False
            for p in _PREFIXES:
                if k.startswith(p):
                    k, changed = k[len(p):], True
        out[k] = v
    return out


def load_convnext_weights(model: ConvNeXt, path: str | os.PathLike, strict: bool = False) -> LoadReport:
    """Load official-style ConvNeXt weights into ``model``.

    Keys already in this module's naming are accepted as well (e.g. a unipad export).

    Args:
        path: torch file with a state dict (see module docstring for accepted layouts).
        strict: raise on missing keys or shape mismatches (unexpected keys are reported only).

    Returns:
        ``LoadReport`` with part name ``camera_encoder``: missing (this model's keys the file
        lacks), unexpected (file keys, in the file's naming, with no counterpart here),
        mismatched (same key, different shape; not loaded).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights={path}: file not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as e:
        # mmdet-style files may pickle non-tensor metadata: the user named this file, so trust it
        log.warning("weights=%s: not loadable with weights_only=True (%s); loading the full pickle", path, type(e).__name__)
        try:
            obj = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e2:
            msg = str(e2).splitlines()[0][:120] if str(e2) else ""
            raise ValueError(f"weights={path}: cannot read ({type(e2).__name__}: {msg})") from e2
    src = _unwrap_state_dict(obj, path)
    own = model.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    unexpected: list[str] = []
    for k, v in src.items():
        name = k if k in own else official_to_unipad_key(k)
        if name is None or name not in own:
            unexpected.append(k)
        else:
            mapped[name] = v
    part = "camera_encoder"
    report = LoadReport()
    report.missing[part] = sorted(set(own) - set(mapped))
    report.unexpected[part] = sorted(unexpected)
    report.mismatched[part] = sorted(k for k, v in mapped.items() if v.shape != own[k].shape)
    if strict and (report.missing[part] or report.mismatched[part]):
        raise ValueError(
            f"weights={path}: {len(report.missing[part])} missing and {len(report.mismatched[part])} "
            f"shape-mismatched keys (e.g. {(report.missing[part] + report.mismatched[part])[:3]}); "
            f"set weights_strict=false to load anyway"
        )
    usable = {k: v for k, v in mapped.items() if v.shape == own[k].shape}
    model.load_state_dict(usable, strict=False)
    report.loaded.append(part)
    return report
