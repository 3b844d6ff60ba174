"""Official UniPAD checkpoints (mmdetection3d 0.17 / mmcv 1.x, spconv 1.x) <-> unipad hand-off parts.

The official model (``UVTRSSL``) keeps its modules under these prefixes; each maps onto one unipad part:

==================================  =======================  ==================================================
official prefix                     unipad part              official module
==================================  =======================  ==================================================
``pts_middle_encoder.``             ``lidar_encoder``        MaskSparseEncoderHD (SECOND-style sparse encoder)
``pts_backbone.`` + ``pts_neck.``   ``lidar_dense_encoder``  SECOND3D + SECOND3DFPN (dense 3D stage)
``img_backbone.``                   ``camera_encoder``       MaskConvNeXt (facebookresearch block names)
``img_neck.``                       ``fpn``                  CustomFPN (mmcv ConvModule: ``*.conv.weight``)
``pts_bbox_head.render_conv.``      ``projection``           Conv3d(bias) + BN3d + ReLU
==================================  =======================  ==================================================

Not converted (reported as unused): the camera view transform (``input_proj``, ``depth_net``,
``pts_bbox_head.view_trans``; its layers differ from unipad's LSS depth net, see docs/interop.md), the
renderer / field and every detection head.

Layouts: spconv 1.x (the official code) stores sparse conv weights [kz, ky, kx, C_in, C_out]; unipad (and
spconv 2.x) store [C_out, kz, ky, kx, C_in]. The official ``conv_out`` (a 1x1x1 SparseConv3d) is unipad's
``neck.0`` ``nn.Linear`` ([C_out, C_in]). The official ``render_conv`` has a conv bias that unipad's
projection lacks; it is folded into the BatchNorm's running mean (``running_mean - bias``), which gives
the same outputs in training and evaluation mode.

Everything here works on state dicts; :func:`target_shapes` reads the expected keys and shapes from
built unipad modules (the paper preset's, for the CLI ``convert.py from-official``). The official file is read by
:func:`read_official_checkpoint`; the converted parts are written as a unipad export by
:func:`unipad.artifacts.export.write_export` (with ``converted_from``).
"""
from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from unipad.artifacts.checkpoint import check_finite, load_user_file
from unipad.encoders.camera_convnext import official_to_unipad_key, unipad_to_official_key

__all__ = [
    "CONVERTIBLE_PARTS", "MODALITY_PARTS", "KeyReport", "from_official", "read_official_checkpoint",
    "target_shapes", "to_official",
]

# parts that have an official counterpart, per modality (the view transform has none, see the module doc)
MODALITY_PARTS: dict[str, tuple[str, ...]] = {
    "lidar": ("lidar_encoder", "lidar_dense_encoder", "projection"),
    "camera": ("camera_encoder", "fpn", "projection"),
    "fusion": ("lidar_encoder", "lidar_dense_encoder", "camera_encoder", "fpn", "projection"),
}
CONVERTIBLE_PARTS = MODALITY_PARTS["fusion"]
SPARSE_LAYOUTS = ("auto", "spconv1", "spconv2")

# official keys with no unipad counterpart, by reason (first matching prefix wins)
_UNUSED = [
    (("input_proj.", "depth_net.", "pts_bbox_head.view_trans."),
     "camera view transform: the official input_proj + DepthNet differ from unipad's LSS depth net (not converted)"),
    (("pts_middle_encoder.mtoken", "img_backbone.mtoken"), "learnable mask token (unipad masks by dropping / zeroing)"),
    (("pts_bbox_head.",), "render head / renderer / detection head (not an encoder part)"),
]

_PROJECTION_BIAS = "pts_bbox_head.render_conv.0.bias"
ShapeTable = Mapping[str, Mapping[str, torch.Size]]


@dataclass
class KeyReport:
    """What a conversion did, key by key.

    Attributes:
        mapped: part -> [(source key, destination key)] for every tensor written.
        unused: reason -> source keys not written (heads, renderer, other modalities, ...).
        unfilled: part -> destination keys the source did not provide.
        mismatched: (source key, destination key, converted shape, expected shape) not written.
        defaulted: destination keys filled with a default (a BatchNorm's ``num_batches_tracked`` = 0).
        folded: source keys folded into another tensor (a conv bias into a BN running mean).
        notes: one-line remarks (the sparse layout detected, parts left out, ...).
    """

    mapped: dict[str, list[tuple[str, str]]] = field(default_factory=dict)
    unused: dict[str, list[str]] = field(default_factory=dict)
    unfilled: dict[str, list[str]] = field(default_factory=dict)
    mismatched: list[tuple[str, str, tuple, tuple]] = field(default_factory=list)
    defaulted: list[str] = field(default_factory=list)
    folded: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def summary(self, targets: ShapeTable | None = None) -> str:
        """Counts per part (``filled/expected``), then the unused / unfilled / mismatched totals."""
        lines = []
        for part, pairs in self.mapped.items():
            total = f"/{len(targets[part])}" if targets and part in targets else ""
            lines.append(f"{part}: {len(pairs)}{total} keys filled, {len(self.unfilled.get(part, []))} unfilled")
        n_unused = sum(len(v) for v in self.unused.values())
        lines.append(f"source keys unused: {n_unused}; shape mismatches: {len(self.mismatched)}; "
                     f"defaulted: {len(self.defaulted)}; folded: {len(self.folded)}")
        return "\n".join(lines + [f"note: {n}" for n in self.notes])

    def text(self, targets: ShapeTable | None = None) -> str:
        """The full report: the summary, then every key (one per line)."""
        out = ["# key report", self.summary(targets), ""]
        for part, pairs in self.mapped.items():
            out.append(f"## {part}: mapped ({len(pairs)})")
            out += [f"  {src} -> {dst}" for src, dst in pairs]
        for part, keys in self.unfilled.items():
            if keys:
                out.append(f"## {part}: unfilled ({len(keys)})")
                out += [f"  {k}" for k in keys]
        if self.mismatched:
            out.append(f"## shape mismatches ({len(self.mismatched)})")
            out += [f"  {s} -> {d}: {list(a)} vs expected {list(b)}" for s, d, a, b in self.mismatched]
        for title, keys in (("defaulted", self.defaulted), ("folded", self.folded)):
            if keys:
                out.append(f"## {title} ({len(keys)})")
                out += [f"  {k}" for k in keys]
        for why, keys in self.unused.items():
            out.append(f"## unused ({len(keys)}): {why}")
            out += [f"  {k}" for k in keys]
        return "\n".join(out) + "\n"


# --- reading --------------------------------------------------------------------------------------

def read_official_checkpoint(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The state dict of an mmcv checkpoint (``{"state_dict": sd, "meta": ...}``, or a bare state dict),
    ``module.`` prefixes stripped; one-line errors naming the file (also for NaN/Inf tensors, the first keys named)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    obj = load_user_file(path, str(path))
    if isinstance(obj, dict):
        for key in ("state_dict", "model"):
            if isinstance(obj.get(key), dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not obj or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in obj.items()):
        raise ValueError(f"{path}: expected an mmcv checkpoint with a 'state_dict' of tensors (or a bare state dict)")
    check_finite(obj, str(path))
    return {k.removeprefix("module."): v for k, v in obj.items()}


def target_shapes(modules: Mapping[str, nn.Module]) -> dict[str, dict[str, torch.Size]]:
    """part -> our key -> shape, from built modules (meta-device modules are fine)."""
    return {name: {k: v.shape for k, v in m.state_dict().items()} for name, m in modules.items()}


# --- official -> unipad key rules -----------------------------------------------------------------

def _lidar_key(rest: str) -> tuple[str, str] | None:
    """(our key, kind) for a key under ``pts_middle_encoder.``; kind: "sparse" | "plain"."""
    m = re.fullmatch(r"conv_input\.0\.weight", rest)
    if m:
        return "stem.0.weight", "sparse"
    m = re.fullmatch(r"conv_input\.1\.(.+)", rest)
    if m:
        return f"stem.1.{m[1]}", "plain"
    m = re.fullmatch(r"encoder_layers\.encoder_layer(\d+)\.(\d+)\.((?:conv|bn)[12])\.(.+)", rest)
    if m:  # a residual block: stage i's blocks open level i-1 (after its down conv when i > 1)
        i, j = int(m[1]), int(m[2])
        return f"levels.{i - 1}.{j + (1 if i > 1 else 0)}.{m[3]}.{m[4]}", "sparse" if m[3].startswith("conv") else "plain"
    m = re.fullmatch(r"encoder_layers\.encoder_layer(\d+)\.\d+\.([01])\.(.+)", rest)
    if m:  # the strided conv closing stage i is the conv opening our level i
        return f"levels.{int(m[1])}.0.{m[2]}.{m[3]}", "sparse" if m[2] == "0" else "plain"
    if rest == "conv_out.0.weight":
        return "neck.0.weight", "sparse"
    m = re.fullmatch(r"conv_out\.1\.(.+)", rest)
    if m:
        return f"neck_bn.{m[1]}", "plain"
    return None


def _rule(key: str) -> tuple[str, str, str] | None:
    """(part, our key, kind) for one official key, or None (no counterpart)."""
    if key.startswith("pts_middle_encoder."):
        got = _lidar_key(key[len("pts_middle_encoder."):])
        return None if got is None else ("lidar_encoder", *got)
    m = re.fullmatch(r"pts_backbone\.blocks\.(\d+)\.(\d+)\.(.+)", key)
    if m:
        return "lidar_dense_encoder", f"stages.{m[1]}.{m[2]}.{m[3]}", "plain"
    m = re.fullmatch(r"pts_neck\.deblocks\.(\d+)\.(\d+)\.(.+)", key)
    if m:
        return "lidar_dense_encoder", f"lateral.{m[1]}.{m[2]}.{m[3]}", "plain"
    if key.startswith("img_backbone.") and not key.startswith("img_backbone.mtoken"):
        ours = official_to_unipad_key(key[len("img_backbone."):])
        return None if ours is None else ("camera_encoder", ours, "plain")
    m = re.fullmatch(r"img_neck\.(lateral_convs|fpn_convs)\.(\d+)\.conv\.(weight|bias)", key)
    if m:
        return "fpn", f"{m[1]}.{m[2]}.{m[3]}", "plain"
    m = re.fullmatch(r"pts_bbox_head\.render_conv\.0\.weight", key)
    if m:
        return "projection", "layers.0.weight", "plain"
    m = re.fullmatch(r"pts_bbox_head\.render_conv\.1\.(.+)", key)
    if m:
        return "projection", f"layers.1.{m[1]}", "plain"
    return None


def _unused_reason(key: str) -> str:
    for prefixes, why in _UNUSED:
        if key.startswith(prefixes):
            return why
    return "no counterpart in unipad's encoder parts"


def _sparse_from_official(t: torch.Tensor, expected: torch.Size, layout: str, key: str) -> tuple[torch.Tensor, str]:
    """An official sparse conv weight in our layout ([C_out, kz, ky, kx, C_in], or [C_out, C_in] for a
    1x1x1 conv that is an ``nn.Linear`` here); returns (tensor, layout used)."""
    if t.dim() != 5:
        raise ValueError(f"{key}: expected a 5-D sparse conv weight, got shape {list(t.shape)}")
    if len(expected) == 2:  # our nn.Linear [C_out, C_in] = a 1x1x1 sparse conv
        if layout != "spconv2" and t.shape[:3] == (1, 1, 1):
            return t.reshape(t.shape[3], t.shape[4]).t().contiguous(), "spconv1"
        if layout != "spconv1" and t.shape[1:4] == (1, 1, 1):
            return t.reshape(t.shape[0], t.shape[4]).contiguous(), "spconv2"
        return t, layout
    as_v1 = tuple(expected[1:4]) + (expected[4], expected[0])
    if layout == "spconv1" or (layout == "auto" and tuple(t.shape) == as_v1):
        return t.permute(4, 0, 1, 2, 3).contiguous(), "spconv1"
    return t, "spconv2"  # already [C_out, kz, ky, kx, C_in] (or a mismatch, caught by the shape check)


def from_official(
    state: Mapping[str, torch.Tensor],
    targets: ShapeTable,
    modality: str = "fusion",
    sparse_layout: str = "auto",
) -> tuple[dict[str, dict[str, torch.Tensor]], KeyReport]:
    """Official state dict -> unipad parts (only the keys that map, in our layouts).

    Args:
        state: the official state dict (``read_official_checkpoint``).
        targets: part -> our key -> expected shape (``target_shapes`` of the modules to fill); parts not
            in ``MODALITY_PARTS[modality]`` are ignored.
        modality: "lidar" | "camera" | "fusion": which parts to fill.
        sparse_layout: "auto" (per tensor, by shape; spconv 1.x when ambiguous) | "spconv1" | "spconv2".

    Returns:
        (parts: part -> state dict, holding every part that received at least one tensor; report).
    """
    if modality not in MODALITY_PARTS:
        raise ValueError(f"modality={modality!r}: expected one of {sorted(MODALITY_PARTS)}")
    if sparse_layout not in SPARSE_LAYOUTS:
        raise ValueError(f"sparse_layout={sparse_layout!r}: expected one of {list(SPARSE_LAYOUTS)}")
    wanted = [p for p in MODALITY_PARTS[modality] if p in targets]
    report = KeyReport()
    parts: dict[str, dict[str, torch.Tensor]] = {p: {} for p in wanted}
    sources: dict[tuple[str, str], str] = {}
    layouts: set[str] = set()
    for key in sorted(state):
        if key == _PROJECTION_BIAS:
            continue  # folded below
        rule = _rule(key)
        if rule is None:
            report.unused.setdefault(_unused_reason(key), []).append(key)
            continue
        part, ours, kind = rule
        if part not in parts:
            why = f"part '{part}' not converted for modality={modality}" if part not in MODALITY_PARTS[modality] \
                else f"part '{part}' has no target module"
            report.unused.setdefault(why, []).append(key)
            continue
        if (part, ours) in sources:
            raise ValueError(f"{key}: maps to {part}.{ours} like {sources[part, ours]} (an encoder layout other than "
                             "the official basic-block one?)")
        expected = targets[part].get(ours)
        if expected is None:
            report.mismatched.append((key, f"{part}.{ours}", tuple(state[key].shape), ()))
            continue
        t = state[key]
        if kind == "sparse":
            t, used = _sparse_from_official(t, expected, sparse_layout, key)
            layouts.add(used)
        if tuple(t.shape) != tuple(expected):
            report.mismatched.append((key, f"{part}.{ours}", tuple(t.shape), tuple(expected)))
            continue
        sources[part, ours] = key
        parts[part][ours] = t.detach().clone()
        report.mapped.setdefault(part, []).append((key, ours))
    _fold_projection_bias(state, parts, report)
    for part in wanted:
        for k in sorted(set(targets[part]) - set(parts[part])):
            if k.endswith("num_batches_tracked") and parts[part]:
                parts[part][k] = torch.tensor(0, dtype=torch.long)
                report.defaulted.append(f"{part}.{k}")
        report.unfilled[part] = sorted(set(targets[part]) - set(parts[part]))
    for part in wanted:
        if not parts[part]:
            del parts[part]
            report.notes.append(f"part '{part}': no official key maps to it (left out of the output)")
    if layouts:
        report.notes.append(f"sparse conv weights read as {' + '.join(sorted(layouts))} layout")
    return parts, report


def _fold_projection_bias(state: Mapping[str, torch.Tensor], parts: dict, report: KeyReport) -> None:
    """Fold the official render_conv bias into the BN running mean (our projection conv has no bias)."""
    key = _PROJECTION_BIAS
    proj = parts.get("projection")
    if key not in state or proj is None or "layers.1.running_mean" not in proj:
        if key in state:
            report.unused.setdefault("conv bias without its BatchNorm running mean (not folded)", []).append(key)
        return
    bias = state[key]
    if bias.shape != proj["layers.1.running_mean"].shape:
        report.mismatched.append((key, "projection.layers.1.running_mean", tuple(bias.shape),
                                  tuple(proj["layers.1.running_mean"].shape)))
        return
    proj["layers.1.running_mean"] = proj["layers.1.running_mean"] - bias
    report.folded.append(f"{key} -> projection.layers.1.running_mean (running_mean - bias)")


# --- unipad -> official ---------------------------------------------------------------------------

def _blocks_per_level(keys: list[str]) -> dict[int, list[int]]:
    """level -> sorted residual-block indices (``levels.l.k.conv1.weight``)."""
    out: dict[int, set[int]] = {}
    for k in keys:
        m = re.fullmatch(r"levels\.(\d+)\.(\d+)\.conv1\.weight", k)
        if m:
            out.setdefault(int(m[1]), set()).add(int(m[2]))
    return {lv: sorted(v) for lv, v in out.items()}


def _sparse_to_official(t: torch.Tensor, layout: str) -> torch.Tensor:
    """Our [C_out, kz, ky, kx, C_in] (or [C_out, C_in] Linear) -> the official layout."""
    if t.dim() == 2:
        t = t.reshape(t.shape[0], 1, 1, 1, t.shape[1])
    return t.permute(1, 2, 3, 4, 0).contiguous() if layout == "spconv1" else t.contiguous()


def lidar_key_to_official(key: str, blocks: dict[int, list[int]]) -> tuple[str, bool] | str:
    """Official key (without prefix) and whether it is a sparse conv weight, or a one-line reason."""
    if key.startswith("stem."):
        return "conv_input." + key[len("stem."):], key == "stem.0.weight"
    m = re.fullmatch(r"levels\.(\d+)\.(\d+)\.((?:conv|bn)[12]\..+)", key)
    if m:
        lv, k = int(m[1]), int(m[2])
        return f"encoder_layers.encoder_layer{lv + 1}.{k - (1 if lv > 0 else 0)}.{m[3]}", m[3].startswith("conv")
    m = re.fullmatch(r"levels\.(\d+)\.0\.([01])\.(.+)", key)
    if m and int(m[1]) > 0:
        lv = int(m[1])
        return f"encoder_layers.encoder_layer{lv}.{len(blocks.get(lv - 1, []))}.{m[2]}.{m[3]}", m[2] == "0"
    if key == "neck.0.weight":
        return "conv_out.0.weight", True
    if key.startswith("neck_bn."):
        return "conv_out.1." + key[len("neck_bn."):], False
    if key.startswith("neck."):
        return ("a multi-scale neck (encoder.neck_scales > 1, the CPU presets' default) has no counterpart in the "
                "official single conv_out: export a run trained with encoder.neck_scales=1 (preset=paper does), "
                "or use --target sparse_encoder, which leaves the neck out")
    return "no counterpart in the official sparse encoder"


def to_official(
    parts: Mapping[str, Mapping[str, torch.Tensor]], sparse_layout: str = "spconv1"
) -> dict[str, torch.Tensor]:
    """unipad parts -> an official-style state dict (prefixed keys, spconv 1.x layout by default).

    The inverse of :func:`from_official` for the convertible parts; other parts (``view_transform``) are
    refused. The projection's conv gets a zero bias (the official conv has one; the fold is undone
    by construction). Raises ``ValueError`` naming the first key that has no official counterpart.
    """
    if sparse_layout not in ("spconv1", "spconv2"):
        raise ValueError(f"sparse_layout={sparse_layout!r}: expected spconv1 or spconv2")
    out: dict[str, torch.Tensor] = {}
    for part, sd in parts.items():
        if part not in CONVERTIBLE_PARTS:
            raise ValueError(f"part '{part}': has no official counterpart (convertible: {list(CONVERTIBLE_PARTS)})")
        for key, t in sd.items():
            name, tensor = _part_key_to_official(part, key, t, sd, sparse_layout)
            out[name] = tensor
        if part == "projection" and "layers.0.weight" in sd:
            out[_PROJECTION_BIAS] = torch.zeros(sd["layers.0.weight"].shape[0])
    return out


def _part_key_to_official(part: str, key: str, t: torch.Tensor, sd: Mapping, layout: str) -> tuple[str, torch.Tensor]:
    t = t.detach().clone()
    if part == "lidar_encoder":
        got = lidar_key_to_official(key, _blocks_per_level(list(sd)))
        if isinstance(got, str):
            raise ValueError(f"lidar_encoder key {key}: {got}")
        name, sparse = got
        return "pts_middle_encoder." + name, _sparse_to_official(t, layout) if sparse else t
    rules: dict[str, list[tuple[str, Callable[[re.Match], str]]]] = {
        "lidar_dense_encoder": [(r"stages\.(\d+)\.(\d+)\.(.+)", lambda m: f"pts_backbone.blocks.{m[1]}.{m[2]}.{m[3]}"),
                                (r"lateral\.(\d+)\.(\d+)\.(.+)", lambda m: f"pts_neck.deblocks.{m[1]}.{m[2]}.{m[3]}")],
        "camera_encoder": [(r"(.+)", lambda m: "img_backbone." + unipad_to_official_key(m[1]))],
        "fpn": [(r"(lateral_convs|fpn_convs)\.(\d+)\.(weight|bias)", lambda m: f"img_neck.{m[1]}.{m[2]}.conv.{m[3]}")],
        "projection": [(r"layers\.([01])\.(.+)", lambda m: f"pts_bbox_head.render_conv.{m[1]}.{m[2]}")],
    }
    for pattern, fn in rules[part]:
        m = re.fullmatch(pattern, key)
        if m:
            return fn(m), t
    raise ValueError(f"{part} key {key}: no counterpart in the official model"
                     + (" (the official render_conv has one layer)" if part == "projection" else ""))
