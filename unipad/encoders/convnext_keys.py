"""ImageNet ConvNeXt V1 checkpoints in their key schemes -> the keys of ``camera_convnext.ConvNeXt``.

Every scheme stores the same tensors (stem conv + LayerNorm, three LayerNorm + 2x2-conv downsamples, blocks of
depthwise 7x7 conv, LayerNorm, two Linear layers and a per-channel layer scale) under its own names. ``i`` is
the stage (0..3), ``j`` the block within it, ``k`` (1..3) the downsample in front of stage ``k``:

======================  =====================  =========================  =============================  ===============
ours                    official / spark       timm                       torchvision                    shape
======================  =====================  =========================  =============================  ===============
stem.0                  downsample_layers.0.0  stem.0                     features.0.0                   [C0, 3, 4, 4]
stem.1                  downsample_layers.0.1  stem.1                     features.0.1                   [C0]
downsamples.(k-1).norm  downsample_layers.k.0  stages.k.downsample.0      features.(2k).0                [C(k-1)]
downsamples.(k-1).conv  downsample_layers.k.1  stages.k.downsample.1      features.(2k).1                [Ck,C(k-1),2,2]
stages.i.j.dwconv       stages.i.j.dwconv      stages.i.blocks.j.conv_dw  features.(2i+1).j.block.0      [C,1,7,7]
stages.i.j.norm         stages.i.j.norm        stages.i.blocks.j.norm     features.(2i+1).j.block.2      [C]
stages.i.j.pwconv1      stages.i.j.pwconv1     stages.i.blocks.j.mlp.fc1  features.(2i+1).j.block.3      [4C,C]
stages.i.j.pwconv2      stages.i.j.pwconv2     stages.i.blocks.j.mlp.fc2  features.(2i+1).j.block.5      [C,4C]
stages.i.j.layer_scale  stages.i.j.gamma       stages.i.blocks.j.gamma    features.(2i+1).j.layer_scale  [C]; tv [C,1,1]
out_norms.i             norm{i} (detection)    -                          -                              [Ci]
======================  =====================  =========================  =============================  ===============

(each row: ``.weight`` and ``.bias``; the layer scale is one tensor). Conversions: torchvision's layer scale
``[C, 1, 1]`` -> ``[C]``; timm's 1x1-conv MLP (``conv_mlp=True`` models) ``[O, I, 1, 1]`` -> ``[O, I]``.
Classifier keys have no counterpart and are reported as unexpected: ``norm.*`` + ``head.*`` (official),
``head.norm.*`` + ``head.fc.*`` (timm), ``classifier.0.*`` + ``classifier.2.*`` (torchvision), ``norm.*`` +
``fc.*`` (SparK's fine-tuned classifier). ``unipad`` is this encoder's own naming (a ``state_dict()`` saved
from it), mapped one to one.

``spark`` is the SparK self-supervised ConvNeXt (the ``convnext{S,B,L}_1kpretrained_official_style.pth``
releases that UniPAD starts its camera pre-training from): the facebookresearch names, saved from the
encoder built with ``num_classes=0``, so without ``norm`` / ``head``; its sparse LayerNorms subclass
``nn.LayerNorm`` and keep plain ``weight`` / ``bias``. SparK's resumable ``*_withdecoder_*_spark_style.pth``
wraps it as ``{"module": {"sparse_encoder.sp_cnn.<key>": ..., "dense_decoder.*": ..., "config": {...}}}``.

Files: a bare state dict, or one under ``"state_dict"`` (mmcv), ``"model"`` (facebookresearch) or
``"module"`` (SparK); non-tensor entries are dropped; the prefixes in ``PREFIXES`` are stripped (stacked ones
too). ``detect_scheme`` names the scheme from the keys (see there).
"""
from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from pathlib import Path

import torch

from unipad.artifacts.checkpoint import load_user_file

__all__ = [
    "PREFIXES", "SCHEMES", "WEIGHTS_SCHEMES", "detect_scheme", "map_state_dict", "official_to_unipad_key",
    "read_weights_file", "unipad_to_official_key",
]

SCHEMES = ("official", "timm", "torchvision", "spark", "unipad")
WEIGHTS_SCHEMES = ("auto", *SCHEMES)
# wrapper prefixes stripped from every key (DataParallel, mmdet detectors, UniPAD, SparK's pre-training model)
PREFIXES = ("module.", "img_backbone.", "backbone.", "encoder.", "sparse_encoder.sp_cnn.")
SPARK_PREFIX = "sparse_encoder.sp_cnn."

Converter = Callable[[torch.Tensor], torch.Tensor]
Rule = tuple[re.Pattern[str], Callable[[re.Match[str]], str], "Converter | None"]
_WB = r"(weight|bias)"  # a module's two tensors
_BLOCK_PARTS = ("dwconv", "norm", "pwconv1", "pwconv2")


def _squeeze_1x1(t: torch.Tensor) -> torch.Tensor:
    """A 1x1 conv weight [O, I, 1, 1] as a Linear weight [O, I] (other tensors unchanged)."""
    return t.flatten(1) if t.dim() == 4 and tuple(t.shape[2:]) == (1, 1) else t


def _layer_scale_1d(t: torch.Tensor) -> torch.Tensor:
    """torchvision's layer scale [C, 1, 1] as [C] (other tensors unchanged)."""
    return t.reshape(-1) if t.dim() == 3 and tuple(t.shape[1:]) == (1, 1) else t


def _rule(pattern: str, target: Callable[[re.Match[str]], str], convert: Converter | None = None) -> Rule:
    return re.compile(pattern), target, convert


_OFFICIAL_RULES: list[Rule] = [
    _rule(rf"^downsample_layers\.0\.0\.{_WB}$", lambda m: f"stem.0.{m[1]}"),
    _rule(rf"^downsample_layers\.0\.1\.{_WB}$", lambda m: f"stem.1.{m[1]}"),
    _rule(rf"^downsample_layers\.([1-3])\.0\.{_WB}$", lambda m: f"downsamples.{int(m[1]) - 1}.norm.{m[2]}"),
    _rule(rf"^downsample_layers\.([1-3])\.1\.{_WB}$", lambda m: f"downsamples.{int(m[1]) - 1}.conv.{m[2]}"),
    _rule(r"^stages\.([0-3])\.(\d+)\.gamma$", lambda m: f"stages.{m[1]}.{m[2]}.layer_scale"),
    _rule(rf"^stages\.([0-3])\.(\d+)\.({'|'.join(_BLOCK_PARTS)})\.{_WB}$", lambda m: m[0]),
    _rule(rf"^norm([0-3])\.{_WB}$", lambda m: f"out_norms.{m[1]}.{m[2]}"),
]
_TIMM_BLOCK = {"conv_dw": "dwconv", "norm": "norm", "mlp.fc1": "pwconv1", "mlp.fc2": "pwconv2"}
_TIMM_RULES: list[Rule] = [
    _rule(rf"^stem\.([01])\.{_WB}$", lambda m: m[0]),
    _rule(rf"^stages\.([1-3])\.downsample\.0\.{_WB}$", lambda m: f"downsamples.{int(m[1]) - 1}.norm.{m[2]}"),
    _rule(rf"^stages\.([1-3])\.downsample\.1\.{_WB}$", lambda m: f"downsamples.{int(m[1]) - 1}.conv.{m[2]}"),
    _rule(r"^stages\.([0-3])\.blocks\.(\d+)\.gamma$", lambda m: f"stages.{m[1]}.{m[2]}.layer_scale"),
    _rule(rf"^stages\.([0-3])\.blocks\.(\d+)\.(conv_dw|norm)\.{_WB}$",
          lambda m: f"stages.{m[1]}.{m[2]}.{_TIMM_BLOCK[m[3]]}.{m[4]}"),
    _rule(rf"^stages\.([0-3])\.blocks\.(\d+)\.(mlp\.fc[12])\.{_WB}$",
          lambda m: f"stages.{m[1]}.{m[2]}.{_TIMM_BLOCK[m[3]]}.{m[4]}", _squeeze_1x1),
]
_TV_BLOCK = {"0": "dwconv", "2": "norm", "3": "pwconv1", "5": "pwconv2"}
_TORCHVISION_RULES: list[Rule] = [
    _rule(rf"^features\.0\.([01])\.{_WB}$", lambda m: f"stem.{m[1]}.{m[2]}"),
    _rule(rf"^features\.([246])\.0\.{_WB}$", lambda m: f"downsamples.{int(m[1]) // 2 - 1}.norm.{m[2]}"),
    _rule(rf"^features\.([246])\.1\.{_WB}$", lambda m: f"downsamples.{int(m[1]) // 2 - 1}.conv.{m[2]}"),
    _rule(rf"^features\.([1357])\.(\d+)\.block\.([0235])\.{_WB}$",
          lambda m: f"stages.{int(m[1]) // 2}.{m[2]}.{_TV_BLOCK[m[3]]}.{m[4]}"),
    _rule(r"^features\.([1357])\.(\d+)\.layer_scale$", lambda m: f"stages.{int(m[1]) // 2}.{m[2]}.layer_scale",
          _layer_scale_1d),
]
_UNIPAD_RULES: list[Rule] = [
    _rule(rf"^(stem\.[01]|downsamples\.[0-2]\.(norm|conv)|stages\.[0-3]\.\d+\.({'|'.join(_BLOCK_PARTS)})"
          rf"|out_norms\.[0-3])\.{_WB}$", lambda m: m[0]),
    _rule(r"^stages\.[0-3]\.\d+\.layer_scale$", lambda m: m[0]),
]
RULES: dict[str, list[Rule]] = {
    "official": _OFFICIAL_RULES, "spark": _OFFICIAL_RULES, "timm": _TIMM_RULES,
    "torchvision": _TORCHVISION_RULES, "unipad": _UNIPAD_RULES,
}

# keys that only one layout family has (official and spark share theirs)
_MARKERS: dict[str, re.Pattern[str]] = {
    "torchvision": re.compile(r"^features\.\d+\."),
    "timm": re.compile(r"^stages\.\d+\.(blocks|downsample)\."),
    "official": re.compile(r"^downsample_layers\.\d+\."),
    "unipad": re.compile(r"^(downsamples\.\d+\.|out_norms\.\d+\.|stages\.\d+\.\d+\.layer_scale$)"),
}
_OFFICIAL_HEAD = re.compile(r"^(head|norm[0-3]?)\.")


def official_to_unipad_key(key: str) -> str | None:
    """One facebookresearch ConvNeXt key in this encoder's naming (None: no counterpart, e.g. the
    classifier's ``norm.*`` / ``head.*``)."""
    return _map_key(key, _OFFICIAL_RULES)[0]


def unipad_to_official_key(key: str) -> str:
    """Inverse of ``official_to_unipad_key`` (for writing official-style files, e.g. ``convert.py``)."""
    rules = [
        (r"^stem\.([01])\.(.+)$", lambda m: f"downsample_layers.0.{m[1]}.{m[2]}"),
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


def _map_key(key: str, rules: list[Rule]) -> tuple[str | None, Converter | None]:
    for pattern, target, convert in rules:
        m = pattern.match(key)
        if m:
            return target(m), convert
    return None, None


def read_weights_file(
    path: str | os.PathLike, key: str = "encoder.weights"
) -> tuple[dict[str, torch.Tensor], set[str]]:
    """The tensors of a classification checkpoint, wrapper and prefixes removed.

    Args:
        path: a torch file (see the module docstring for the accepted layouts).
        key: the config key that named ``path``, for the error messages.

    Returns:
        (state dict with the prefixes stripped, the set of prefixes that were stripped).

    Raises:
        ValueError: one line naming ``key`` and the file: not found, unreadable, a unipad export (use
            ``encoder.init=stage``), no tensors, or two keys that read alike once the prefixes are gone.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{key}={path}: file not found (expected an ImageNet ConvNeXt checkpoint)")
    obj = load_user_file(path, f"{key}={path}")
    if isinstance(obj, dict) and "format_version" in obj and "parts" in obj:
        raise ValueError(f"{key}={path}: a unipad export (pretrained.pt), not an ImageNet checkpoint; "
                         f"load it with encoder.init=stage")
    if isinstance(obj, dict):
        for wrapper in ("state_dict", "model", "module"):
            if isinstance(obj.get(wrapper), dict):
                obj = obj[wrapper]
                break
    items = obj.items() if isinstance(obj, dict) else ()
    tensors = {k: v for k, v in items if isinstance(k, str) and torch.is_tensor(v)}
    if not tensors:
        raise ValueError(f"{key}={path}: expected a state dict of tensors (bare, or under 'state_dict' / 'model' / "
                         f"'module'), got {type(obj).__name__}")
    out: dict[str, torch.Tensor] = {}
    origin: dict[str, str] = {}
    stripped: set[str] = set()
    for k, v in tensors.items():
        name = k
        changed = True
        while changed:  # stacked prefixes, e.g. "module.backbone."
            changed = False
            for p in PREFIXES:
                if name.startswith(p):
                    name, changed = name[len(p):], True
                    stripped.add(p)
        if name in out:
            raise ValueError(f"{key}={path}: keys {origin[name]!r} and {k!r} both read as {name!r} once the "
                             f"prefixes {list(PREFIXES)} are stripped")
        out[name], origin[name] = v, k
    return out, stripped


def detect_scheme(keys: Iterable[str], stripped: Iterable[str] = ()) -> list[str]:
    """The key schemes whose characteristic names occur in ``keys`` (empty: none; more than one: a mix).

    ``torchvision``: ``features.N.*``; ``timm``: ``stages.N.blocks.*`` / ``stages.N.downsample.*``;
    ``unipad``: ``downsamples.*`` / ``out_norms.*`` / ``stages.i.j.layer_scale``;
    ``downsample_layers.*`` is ``spark`` when the file had SparK's ``sparse_encoder.sp_cnn.`` prefix, SparK's
    ``fc.*`` classifier, or neither a classifier nor output norms (SparK saves its encoder with
    ``num_classes=0``), else ``official`` (an ImageNet classifier's ``head.*``, a detection backbone's
    ``norm{i}.*``). Both map alike.

    Args:
        keys: the state dict's keys, prefixes stripped (``read_weights_file``).
        stripped: the prefixes ``read_weights_file`` removed.
    """
    keys = list(keys)
    found = [s for s, marker in _MARKERS.items() if any(marker.match(k) for k in keys)]
    if "official" in found:
        spark = (SPARK_PREFIX in set(stripped) or any(k.startswith("fc.") for k in keys)
                 or not any(_OFFICIAL_HEAD.match(k) for k in keys))
        found[found.index("official")] = "spark" if spark else "official"
    return found


def map_state_dict(
    state: dict[str, torch.Tensor], scheme: str
) -> tuple[dict[str, tuple[str, torch.Tensor]], list[str]]:
    """Rename (and where the scheme needs it, reshape) every tensor of ``state`` into this encoder's names.

    Args:
        state: source state dict in ``scheme``'s names (prefixes stripped).
        scheme: one of ``SCHEMES``.

    Returns:
        (target key -> (source key, tensor in our layout), source keys with no counterpart, sorted).
        Shapes are not checked against a model here.
    """
    if scheme not in RULES:
        raise ValueError(f"encoder.weights_scheme={scheme!r}: expected one of {', '.join(WEIGHTS_SCHEMES)}")
    mapped: dict[str, tuple[str, torch.Tensor]] = {}
    unexpected: list[str] = []
    for key in sorted(state):
        target, convert = _map_key(key, RULES[scheme])
        if target is None:
            unexpected.append(key)
            continue
        if target in mapped:  # cannot happen with the tables above; guards against a broken rule
            raise ValueError(f"scheme {scheme}: {mapped[target][0]!r} and {key!r} both map to {target!r}")
        mapped[target] = (key, convert(state[key]) if convert else state[key])
    return mapped, unexpected
