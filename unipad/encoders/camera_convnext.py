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

Initialisation (``init``): ``random`` (the official truncated-normal init), ``file`` (an ImageNet ConvNeXt
checkpoint at ``weights`` in one of the key schemes of ``unipad.encoders.convnext_keys``: ``official``,
``timm``, ``torchvision``, ``spark`` or ``unipad``; ``weights_scheme=auto`` detects it) or ``stage`` (the
``camera_encoder`` part of a unipad ``pretrained.pt`` export at ``weights``, every key matched). Every load
keeps its key report on the module (``init_report``) and logs it.
"""
from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from unipad.artifacts.checkpoint import non_finite_tensors
from unipad.artifacts.handoff import LoadReport, load_pretrained
from unipad.encoders.convnext_keys import (
    WEIGHTS_SCHEMES,
    detect_scheme,
    map_state_dict,
    official_to_unipad_key,
    read_weights_file,
    unipad_to_official_key,
)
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
INIT_CHOICES = ("random", "file", "stage")
PART = "camera_encoder"  # this encoder's part name in a pretrained.pt export
# re-exported: unipad.interop.official maps the official UniPAD img_backbone keys with these
__all__ = ["ConvNeXt", "InitResult", "load_convnext_weights", "load_stage_export", "official_to_unipad_key",
           "unipad_to_official_key"]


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
        init: ``random`` (no file), ``file`` (an ImageNet ConvNeXt checkpoint at ``weights``) or ``stage``
            (the ``camera_encoder`` part of a unipad ``pretrained.pt`` at ``weights``, loaded strictly).
        weights: path of the file ``init`` reads (required for ``file`` / ``stage``; must be None for ``random``).
        weights_scheme: key scheme of an ``init=file`` checkpoint: ``auto`` (detected from its keys and
            logged), ``official``, ``timm``, ``torchvision``, ``spark`` or ``unipad``
            (``unipad.encoders.convnext_keys``).
        weights_strict: ``init=file`` only: fail when the checkpoint lacks a trunk key of this model, has a
            shape mismatch or trunk tensors this model has no room for (another ConvNeXt size); the per-stage
            ``out_norms``, which classifiers lack, may be missing. Otherwise missing / mismatched keys keep their
            initialisation (logged as a warning). ``init=stage`` is always strict.

    Attributes (set by the init):
        init, init_source: the ``init`` choice and the ``weights`` path (None for ``random``).
        init_scheme: the key scheme read (``stage`` for an export; None for ``random``).
        init_report: ``LoadReport`` of the load (part ``camera_encoder``), None for ``random``.
        init_keymap: our key -> source key for every tensor loaded ({} for ``random``).
    """

    def __init__(
        self,
        depths: Sequence[int],
        dims: Sequence[int],
        drop_path_rate: float = 0.0,
        layer_scale_init: float = 1e-6,
        out_indices: Sequence[int] = (0, 1, 2, 3),
        frozen_stages: int = -1,
        init: str = "random",
        weights: str | None = None,
        weights_scheme: str = "auto",
        weights_strict: bool = False,
    ):
        super().__init__()
        if init not in INIT_CHOICES:
            raise ValueError(f"encoder.init={init!r}: expected one of {', '.join(INIT_CHOICES)}")
        if weights_scheme not in WEIGHTS_SCHEMES:
            raise ValueError(f"encoder.weights_scheme={weights_scheme!r}: expected one of {', '.join(WEIGHTS_SCHEMES)}")
        if init == "random" and weights is not None:
            raise ValueError(f"encoder.weights={weights} is set but encoder.init=random: use encoder.init=file "
                             f"(an ImageNet checkpoint) or encoder.init=stage (a pretrained.pt export), or drop "
                             f"encoder.weights")
        if init != "random" and not weights:
            what = "an ImageNet ConvNeXt checkpoint" if init == "file" else "a unipad pretrained.pt export"
            raise ValueError(f"encoder.init={init} needs encoder.weights=PATH ({what}); got {weights!r}")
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

        self.init, self.init_source = init, (None if weights is None else str(weights))
        self.init_scheme: str | None = None
        self.init_report: LoadReport | None = None
        self.init_keymap: dict[str, str] = {}
        if init == "random":
            if self.frozen_stages >= 0:
                # freezing random weights is almost never wanted (a fine-tune's hand-off may still load them)
                log.warning(
                    "ConvNeXt: frozen_stages=%d with encoder.init=random: the stem and stages 0..%d are frozen at "
                    "their random initialisation unless a pre-trained hand-off loads them",
                    self.frozen_stages, self.frozen_stages,
                )
        else:
            loader = load_convnext_weights if init == "file" else load_stage_export
            kwargs = {"scheme": weights_scheme, "strict": weights_strict} if init == "file" else {}
            result = loader(self, weights, **kwargs)
            self.init_scheme, self.init_report, self.init_keymap = result.scheme, result.report, result.keymap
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


# --- initialisation from files ---------------------------------------------------------


@dataclass
class InitResult:
    """What an ``init=file`` / ``init=stage`` load did.

    Attributes:
        report: part ``camera_encoder``: missing (our keys the file lacks), unexpected (file keys, prefixes
            stripped, with no counterpart), mismatched (our keys whose source tensor has another shape; not loaded).
        scheme: the key scheme read (``stage`` for an export).
        auto: whether ``scheme`` was detected (``weights_scheme=auto``).
        keymap: our key -> source key, for every tensor loaded.
    """

    report: LoadReport
    scheme: str
    auto: bool = False
    keymap: dict[str, str] = field(default_factory=dict)


def _log_init(model: nn.Module, result: InitResult, path: str | os.PathLike, init: str) -> None:
    """One summary line (source keys -> encoder keys), then the report, as ``convert.py`` prints its own."""
    r = result.report
    n_src = len(result.keymap) + len(r.unexpected[PART]) + len(r.mismatched[PART])
    detected = "auto-detected" if result.auto else "as set"
    how = f"part {PART}" if init == "stage" else f"scheme {result.scheme} ({detected})"
    log.info("ConvNeXt encoder.init=%s from %s, %s: %d of %d source keys -> %d of %d encoder keys\n%s",
             init, path, how, len(result.keymap), n_src, len(result.keymap), len(model.state_dict()), r.summary())


def load_convnext_weights(
    model: ConvNeXt, path: str | os.PathLike, scheme: str = "auto", strict: bool = False
) -> InitResult:
    """Load an ImageNet ConvNeXt checkpoint (``init=file``) into ``model`` and log its key report.

    Args:
        model: the encoder to fill (its other keys keep their values).
        path: torch file in one of the key schemes of ``unipad.encoders.convnext_keys``.
        scheme: ``auto`` (detected from the keys) or one of ``convnext_keys.SCHEMES``.
        strict: raise when a trunk key is missing, a shape differs, or the file has trunk tensors this model has
            no room for (more blocks: another ConvNeXt size). Missing ``out_norms.*`` are allowed (classification
            checkpoints have no per-stage output norms); other unexpected keys (classifiers) are reported only.

    Returns:
        ``InitResult`` (report, scheme, keymap).

    Raises:
        ValueError: one line naming ``encoder.weights`` and the file: unreadable, NaN / Inf tensors, unknown or
            mixed key layout (with the first keys), no key mapping under an explicit scheme, or (strict) missing,
            mismatched or extra trunk keys.
    """
    if scheme not in WEIGHTS_SCHEMES:
        raise ValueError(f"encoder.weights_scheme={scheme!r}: expected one of {', '.join(WEIGHTS_SCHEMES)}")
    src, stripped = read_weights_file(path)
    first = sorted(src)[:5]
    bad = non_finite_tensors(src)
    if bad:
        raise ValueError(f"encoder.weights={path}: non-finite weights (NaN/Inf) in {sorted(bad)[:3]}; "
                         f"refusing to load them")
    auto = scheme == "auto"
    if auto:
        found = detect_scheme(src, stripped)
        if not found:
            raise ValueError(f"encoder.weights={path}: unknown ConvNeXt key layout (first keys: {first}); expected "
                             f"the official, timm, torchvision, spark or unipad names (encoder.weights_scheme)")
        if len(found) > 1:
            raise ValueError(f"encoder.weights={path}: mixes the key layouts of {' and '.join(found)} (first keys: "
                             f"{first}); set encoder.weights_scheme to the one to read")
        scheme = found[0]
    mapped, unexpected = map_state_dict(src, scheme)
    own = model.state_dict()
    absent = sorted(k for k in mapped if k not in own)  # e.g. the blocks of a deeper model, norm2 without out_norms.2
    extra = [mapped[k][0] for k in absent if not k.startswith("out_norms.")]  # trunk tensors this model has no room for
    unexpected += [mapped.pop(k)[0] for k in absent]
    if not mapped:
        raise ValueError(f"encoder.weights={path}: no key maps to this encoder under encoder.weights_scheme={scheme} "
                         f"(first keys: {first}); try encoder.weights_scheme=auto")
    report = LoadReport()
    report.missing[PART] = sorted(set(own) - set(mapped))
    report.unexpected[PART] = sorted(unexpected)
    report.mismatched[PART] = sorted(k for k, (_, v) in mapped.items() if v.shape != own[k].shape)
    trunk_missing = [k for k in report.missing[PART] if not k.startswith("out_norms.")]
    gaps = (f"{len(trunk_missing)} missing, {len(report.mismatched[PART])} shape-mismatched and {len(extra)} "
            f"extra trunk keys")
    if strict and (trunk_missing or report.mismatched[PART] or extra):
        bad = trunk_missing + [f"{k} {list(mapped[k][1].shape)} vs {list(own[k].shape)}"
                               for k in report.mismatched[PART]] + extra
        raise ValueError(f"encoder.weights={path}: {gaps} under scheme {scheme} (e.g. {bad[:3]}): a checkpoint of "
                         f"another ConvNeXt size? set encoder.weights_strict=false to load anyway")
    usable = {k: v for k, (_, v) in mapped.items() if v.shape == own[k].shape}
    model.load_state_dict(usable, strict=False)
    report.loaded.append(PART)
    result = InitResult(report, scheme, auto, {k: mapped[k][0] for k in sorted(usable)})
    _log_init(model, result, path, "file")
    if trunk_missing or report.mismatched[PART] or extra:
        log.warning("ConvNeXt encoder.weights=%s: %s (missing / mismatched keys keep their initialisation, extra "
                    "ones are not loaded; encoder.weights_strict=true refuses this)", path, gaps)
    return result


def load_stage_export(model: ConvNeXt, path: str | os.PathLike) -> InitResult:
    """Load the ``camera_encoder`` part of a unipad ``pretrained.pt`` (``init=stage``): every key must match.

    Read with ``unipad.artifacts.handoff.load_pretrained``; a missing, unexpected or shape-mismatched key is refused.

    Raises:
        ValueError: one line naming ``encoder.weights`` and the file: not found, not a unipad export, no
            ``camera_encoder`` part, or keys that do not match (the first missing / unexpected / mismatched).
    """
    path = Path(path)
    where = f"encoder.weights={path} (encoder.init=stage)"
    if not path.is_file():
        raise ValueError(f"{where}: file not found (expected a unipad pretrained.pt export)")
    try:
        report = load_pretrained(path, {PART: model}, strict=False)
    except ValueError as e:
        raise ValueError(f"{where}: {str(e).removeprefix(f'pretrained={path}: ')}") from e
    # the output norms of levels this encoder does not return are the only keys it may leave unused (a 2D stage
    # trains all four levels; the camera pre-training returns fewer)
    unused_norms = [k for k in report.unexpected[PART] if re.match(r"out_norms\.[0-3]\.", k)
                    and int(k.split(".")[1]) not in model.out_indices]
    bad = {"missing": report.missing[PART] + report.fresh.get(PART, []),
           "unexpected": [k for k in report.unexpected[PART] if k not in unused_norms],
           "mismatched": report.mismatched[PART]}
    if any(bad.values()):
        counts = ", ".join(f"{len(v)} {t}" for t, v in bad.items())
        first = [f"{t}: {v[:3]}" for t, v in bad.items() if v]
        raise ValueError(f"{where}: part '{PART}' does not match this encoder ({counts}; {'; '.join(first)}); "
                         f"the export comes from another encoder size or out_indices")
    result = InitResult(report, "stage", False, {k: k for k in model.state_dict()})
    _log_init(model, result, path, "stage")
    return result
