"""Official UniPAD checkpoints (mmdetection3d 0.17 / mmcv 1.x, spconv 1.x) <-> unipad hand-off parts.

The official model (``UVTRSSL``) keeps its modules under these prefixes; each maps onto one unipad part:

==================================  =======================  ==================================================
official prefix                     unipad part              official module
==================================  =======================  ==================================================
``pts_middle_encoder.``             ``lidar_encoder``        MaskSparseEncoderHD (SECOND-style sparse encoder)
``pts_backbone.`` + ``pts_neck.``   ``lidar_dense_encoder``  SECOND3D + SECOND3DFPN (dense 3D stage)
``img_backbone.``                   ``camera_encoder``       MaskConvNeXt (facebookresearch block names)
``img_neck.``                       ``fpn``                  CustomFPN / FPN (mmcv ConvModule: ``*.conv.weight``)
``input_proj.`` + ``depth_net.``    ``view_transform``       UVTRSSL.input_proj (1x1 Conv2d) + the depth head
``pts_bbox_head.render_conv.``      ``projection``           Conv3d(bias) + BN3d + ReLU
==================================  =======================  ==================================================

The view transform maps when the target's is one of the two official lifts (:func:`view_transform_layout`):
``lss_aspp_official`` (vs0.075: ``input_proj`` -> ``depth_net.input_proj``, ``DepthNet`` = reduce_conv + 3
BasicBlocks + ASPP + 1x1 conv -> ``depth_net.{reduce,depth}``) or ``uvtr_official`` (vs0.1: ``input_proj`` ->
``level_proj``, ``SimpleDepth`` = one 1x1 conv -> ``depth_net``). Any other target view transform, a depth head of
the other kind or one with a deformable conv (``use_dcn=True``) leaves those keys unused, with the reason.

Not converted (reported as unused): the renderer / field, the volume convs of a fine-tuned view transform
(``pts_bbox_head.view_trans.*``; the pre-training lifts have none) and every detection head.

Layouts: spconv 1.x (the official code) stores sparse conv weights [kz, ky, kx, C_in, C_out]; unipad (and
spconv 2.x) store [C_out, kz, ky, kx, C_in]. The official ``conv_out`` (a 1x1x1 SparseConv3d) is unipad's
``neck.0`` ``nn.Linear`` ([C_out, C_in]). Two official convs have a bias where unipad's conv has none, before a
BatchNorm (``render_conv.0``, ``DepthNet.reduce_conv.0``): the bias is folded into the BN's running mean
(``running_mean - bias``), which gives the same outputs in training and evaluation mode. The official ASPP's pooled
branch is conv (no bias) + BN + ReLU, unipad's is a biased conv + ReLU: the BN is folded into the conv with its
running statistics, exact in evaluation mode only (in training the official BN uses the batch's statistics).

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
    "CONVERTIBLE_PARTS", "MODALITY_PARTS", "VIEW_TRANSFORM_LAYOUTS", "VIEW_TRANSFORM_UNUSED", "KeyReport", "from_official",
    "read_official_checkpoint", "target_shapes", "to_official", "view_transform_layout",
]

# parts that have an official counterpart, per modality (view_transform: only the two official lifts, see above)
MODALITY_PARTS: dict[str, tuple[str, ...]] = {
    "lidar": ("lidar_encoder", "lidar_dense_encoder", "projection"),
    "camera": ("camera_encoder", "fpn", "view_transform", "projection"),
    "fusion": ("lidar_encoder", "lidar_dense_encoder", "camera_encoder", "fpn", "view_transform", "projection"),
}
CONVERTIBLE_PARTS = MODALITY_PARTS["fusion"]
SPARSE_LAYOUTS = ("auto", "spconv1", "spconv2")
# our view transform config -> the official depth head it holds (UVTRSSL: depth_head type)
VIEW_TRANSFORM_LAYOUTS = {"lss_aspp_official": "DepthNet", "uvtr_official": "SimpleDepth"}
BN_EPS = 1e-5  # nn.BatchNorm2d's default, the official DepthNet's ASPP BatchNorms

# official keys with no unipad counterpart, by reason (first matching prefix wins)
_UNUSED = [
    (("pts_middle_encoder.mtoken", "img_backbone.mtoken"), "learnable mask token (unipad masks by dropping / zeroing)"),
    (("pts_bbox_head.view_trans.",),
     "volume convs of a fine-tuned view transform (num_convs > 0; the pre-training lifts have none)"),
    (("pts_bbox_head.",), "render head / renderer / detection head (not an encoder part)"),
]
_VIEW_TRANSFORM_PREFIXES = ("input_proj.", "depth_net.")
VIEW_TRANSFORM_UNUSED = "camera view transform: "  # opens the reasons why an official view transform is not converted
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
    m = re.fullmatch(r"pts_bbox_head\.render_conv\.0\.(weight|bias)", key)
    if m:  # the conv bias is folded into the BN (kind "bias": our key is the running mean it moves)
        return ("projection", "layers.0.weight", "plain") if m[1] == "weight" else \
            ("projection", "layers.1.running_mean", "bias")
    m = re.fullmatch(r"pts_bbox_head\.render_conv\.1\.(.+)", key)
    if m:
        return "projection", f"layers.1.{m[1]}", "plain"
    return None


# --- the camera view transform (input_proj + depth head) -------------------------------------------

def view_transform_layout(keys) -> str | None:
    """Which official lift a built view transform's state-dict keys are (a ``VIEW_TRANSFORM_LAYOUTS`` name), or None."""
    keys = set(keys)
    if {"depth_net.input_proj.weight", "depth_net.reduce.0.weight"} <= keys:
        return "lss_aspp_official"
    if {"level_proj.weight", "depth_net.weight"} <= keys:
        return "uvtr_official"
    return None


def _official_depth_head(state: Mapping[str, torch.Tensor]) -> str | None:
    """The official depth head type the checkpoint holds: "DepthNet" | "SimpleDepth" | "DepthNet+DCN" | None."""
    if any(re.fullmatch(r"depth_net\.depth_conv\.\d+\.conv_offset\..+", k) for k in state):
        return "DepthNet+DCN"
    if "depth_net.reduce_conv.0.weight" in state:
        return "DepthNet"
    return "SimpleDepth" if "depth_net.weight" in state else None


def _aspp_indices(keys, pattern: str) -> set[int]:
    """Positions in a depth-conv Sequential that hold an ASPP (their keys match ``pattern``'s group 1)."""
    return {int(m[1]) for k in keys if (m := re.fullmatch(pattern, k))}


def _view_transform_key(key: str, layout: str, aspp: set[int]) -> tuple[str, str] | None:
    """(our view_transform key, kind) for an official ``input_proj.*`` / ``depth_net.*`` key, or None.

    kind: "plain"; "bias" (a conv bias folded into the BN running mean named); "pool" (the ASPP pooled branch's
    conv or BN, folded together into our biased conv, named by its prefix). ``aspp``: the positions of
    ``depth_net.depth_conv`` that are an ASPP (the official DepthNet: 3 BasicBlocks, the ASPP at 3, the 1x1 at 4).
    """
    if layout == "uvtr_official":  # input_proj -> level_proj, SimpleDepth (a 1x1 Conv2d) -> depth_net
        m = re.fullmatch(r"(input_proj|depth_net)\.(weight|bias)", key)
        return None if m is None else (f"{'level_proj' if m[1] == 'input_proj' else 'depth_net'}.{m[2]}", "plain")
    m = re.fullmatch(r"input_proj\.(weight|bias)", key)
    if m:
        return f"depth_net.input_proj.{m[1]}", "plain"
    if key == "depth_net.reduce_conv.0.bias":
        return "depth_net.reduce.1.running_mean", "bias"
    m = re.fullmatch(r"depth_net\.reduce_conv\.(0\.weight|1\..+)", key)
    if m:
        return f"depth_net.reduce.{m[1]}", "plain"
    m = re.fullmatch(r"depth_net\.depth_conv\.(\d+)\.(.+)", key)
    if m is None:
        return None
    q, rest = f"depth_net.depth.{m[1]}.", m[2]
    if int(m[1]) in aspp:  # ASPP: aspp1..4 -> branches.0..3, global_avg_pool -> pool (folded), conv1/bn1 -> fuse
        rules: list[tuple[str, Callable[[re.Match], tuple[str, str]]]] = [
            (r"aspp(\d+)\.atrous_conv\.weight", lambda r: (f"branches.{int(r[1]) - 1}.0.weight", "plain")),
            (r"aspp(\d+)\.bn\.(.+)", lambda r: (f"branches.{int(r[1]) - 1}.1.{r[2]}", "plain")),
            (r"global_avg_pool\.[12]\..+", lambda r: ("pool.1", "pool")),
            (r"conv1\.weight", lambda r: ("fuse.0.weight", "plain")),
            (r"bn1\.(.+)", lambda r: (f"fuse.1.{r[1]}", "plain")),
        ]
    else:  # an mmdet BasicBlock (conv1, bn1, conv2, bn2) or the final 1x1 conv
        rules = [
            (r"conv1\.weight", lambda r: ("conv1.0.weight", "plain")),
            (r"bn1\.(.+)", lambda r: (f"conv1.1.{r[1]}", "plain")),
            (r"(conv2\.weight|bn2\..+|weight|bias)", lambda r: (r[1], "plain")),
        ]
    for pattern, fn in rules:
        r = re.fullmatch(pattern, rest)
        if r:
            ours, kind = fn(r)
            return q + ours, kind
    return None


def _view_transform_plan(
    state: Mapping[str, torch.Tensor], targets: ShapeTable, modality: str
) -> tuple[Callable[[str], tuple[str, str, str] | None], str | None]:
    """(rule for the official view-transform keys, or the reason they stay unused) for this target."""
    layout = view_transform_layout(targets["view_transform"]) if "view_transform" in targets else None
    head = _official_depth_head(state)
    why = None
    if "view_transform" not in MODALITY_PARTS[modality]:
        why = f"part 'view_transform' not converted for modality={modality}"
    elif layout is None:
        why = (f"{VIEW_TRANSFORM_UNUSED}the target's is neither view_transform=lss_aspp_official nor uvtr_official "
               "(its layers differ from the official input_proj + depth head; not converted)")
    elif head == "DepthNet+DCN":
        why = f"{VIEW_TRANSFORM_UNUSED}a DepthNet with use_dcn=True (unipad's ASPP depth net has no deformable conv)"
    elif head is not None and head != VIEW_TRANSFORM_LAYOUTS[layout]:
        hint = {"SimpleDepth": "a vs0.1 checkpoint: convert it with --experiment paper_abl_pretrain_camera",
                "DepthNet": "a vs0.075 checkpoint: convert it with --experiment paper_pretrain_camera"}[head]
        why = (f"{VIEW_TRANSFORM_UNUSED}the checkpoint's depth head is {head}, the target's view_transform={layout} "
               f"holds a {VIEW_TRANSFORM_LAYOUTS[layout]} ({hint})")
    aspp = _aspp_indices(state, r"depth_net\.depth_conv\.(\d+)\.aspp\d+\..+")

    def rule(key: str) -> tuple[str, str, str] | None:
        got = None if layout is None else _view_transform_key(key, layout, aspp)
        return None if got is None else ("view_transform", *got)

    return rule, why


def _unused_reason(key: str, view_transform_why: str | None = None) -> str:
    if view_transform_why and key.startswith(_VIEW_TRANSFORM_PREFIXES):
        return view_transform_why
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
            in ``MODALITY_PARTS[modality]`` are ignored; ``view_transform`` is filled when
            :func:`view_transform_layout` names its keys (else its official keys are unused, with the reason).
        modality: "lidar" | "camera" | "fusion": which parts to fill.
        sparse_layout: "auto" (per tensor, by shape; spconv 1.x when ambiguous) | "spconv1" | "spconv2".

    Returns:
        (parts: part -> state dict, holding every part that received at least one tensor; report).
    """
    if modality not in MODALITY_PARTS:
        raise ValueError(f"modality={modality!r}: expected one of {sorted(MODALITY_PARTS)}")
    if sparse_layout not in SPARSE_LAYOUTS:
        raise ValueError(f"sparse_layout={sparse_layout!r}: expected one of {list(SPARSE_LAYOUTS)}")
    vt_rule, vt_why = _view_transform_plan(state, targets, modality)
    wanted = [p for p in MODALITY_PARTS[modality] if p in targets and not (p == "view_transform" and vt_why)]
    report = KeyReport()
    parts: dict[str, dict[str, torch.Tensor]] = {p: {} for p in wanted}
    sources: dict[tuple[str, str], str] = {}
    folds: list[tuple[str, str, str, str]] = []  # (source key, part, our key, kind) applied after every copy
    layouts: set[str] = set()
    for key in sorted(state):
        rule = None if vt_why and key.startswith(_VIEW_TRANSFORM_PREFIXES) else (_rule(key) or vt_rule(key))
        if rule is None:
            report.unused.setdefault(_unused_reason(key, vt_why), []).append(key)
            continue
        part, ours, kind = rule
        if part not in parts:
            why = f"part '{part}' not converted for modality={modality}" if part not in MODALITY_PARTS[modality] \
                else f"part '{part}' has no target module"
            report.unused.setdefault(why, []).append(key)
            continue
        if kind in ("bias", "pool"):
            folds.append((key, part, ours, kind))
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
    for key, part, ours, kind in folds:
        if kind == "bias":
            _fold_conv_bias(state[key], key, part, ours, parts, report)
    pools: dict[tuple[str, str], list[str]] = {}
    for key, part, ours, kind in folds:
        if kind == "pool":
            pools.setdefault((part, ours), []).append(key)
    for (part, ours), keys in pools.items():
        _fold_pool_bn(state, keys, part, ours, parts, targets, report)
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
    if "view_transform" in parts:
        report.notes.append(f"view transform converted as {view_transform_layout(targets['view_transform'])}")
    return parts, report


def _fold_conv_bias(bias: torch.Tensor, key: str, part: str, mean_key: str, parts: dict, report: KeyReport) -> None:
    """Fold an official conv bias into the running mean of the BN after our bias-free conv (``running_mean - bias``:
    BN(Wx + b) with mean m equals BN(Wx) with mean m - b, in training mode too, where the batch mean moves by b)."""
    sd = parts[part]
    if mean_key not in sd:
        report.unused.setdefault("conv bias without its BatchNorm running mean (not folded)", []).append(key)
        return
    if bias.shape != sd[mean_key].shape:
        report.mismatched.append((key, f"{part}.{mean_key}", tuple(bias.shape), tuple(sd[mean_key].shape)))
        return
    sd[mean_key] = sd[mean_key] - bias
    report.folded.append(f"{key} -> {part}.{mean_key} (running_mean - bias)")


def _fold_pool_bn(state: Mapping[str, torch.Tensor], keys: list[str], part: str, ours: str, parts: dict,
                  targets: ShapeTable, report: KeyReport) -> None:
    """The official ASPP pooled branch, AvgPool -> conv1x1 (W, no bias) -> BN(gamma, beta, mean, var) -> ReLU, as our
    AvgPool -> conv1x1 (W', b') -> ReLU: s = gamma / sqrt(var + eps), W' = W * s, b' = beta - mean * s (float64).
    Exact in evaluation mode; a training-mode BN would normalise by the batch's statistics instead."""
    prefix = keys[0][: keys[0].index("global_avg_pool.") + len("global_avg_pool.")]
    need = {n: prefix + n for n in ("1.weight", "2.weight", "2.bias", "2.running_mean", "2.running_var")}
    w_key, b_key = f"{ours}.weight", f"{ours}.bias"
    if not all(k in state for k in need.values()):
        report.unused.setdefault("ASPP pooled branch without its conv or every BatchNorm tensor (not folded)",
                                 []).extend(keys)
        return
    w, gamma, beta, mean, var = (state[need[n]].double() for n in need)
    s = gamma / torch.sqrt(var + BN_EPS)
    folded = {w_key: (w * s.view(-1, 1, 1, 1)).to(state[need["1.weight"]].dtype),
              b_key: (beta - mean * s).to(state[need["2.bias"]].dtype)}
    for k, t in folded.items():
        expected = targets[part].get(k)
        if expected is None or tuple(t.shape) != tuple(expected):
            report.mismatched.append((need["1.weight"], f"{part}.{k}", tuple(t.shape), tuple(expected or ())))
            return
    parts[part].update(folded)
    report.mapped.setdefault(part, []).extend([(need["1.weight"], w_key), (need["2.bias"], b_key)])
    report.folded += [f"{k} -> {part}.{w_key} / {b_key} (BatchNorm folded into the conv: exact in evaluation mode)"
                      for k in sorted(keys)]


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

    The inverse of :func:`from_official` for the convertible parts (``view_transform``: the two official lifts
    only, without volume convs). The folds are undone by construction: the projection's and the reduce conv's
    biases are zero, the ASPP pooled branch's BN is the identity (weight 1, bias = our conv bias, mean 0,
    var 1 - eps). Raises ``ValueError`` naming the first key that has no official counterpart.
    """
    if sparse_layout not in ("spconv1", "spconv2"):
        raise ValueError(f"sparse_layout={sparse_layout!r}: expected spconv1 or spconv2")
    out: dict[str, torch.Tensor] = {}
    for part, sd in parts.items():
        if part not in CONVERTIBLE_PARTS:
            raise ValueError(f"part '{part}': has no official counterpart (convertible: {list(CONVERTIBLE_PARTS)})")
        if part == "view_transform":
            out.update(_view_transform_to_official(sd))
            continue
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


def _view_transform_to_official(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Our ``view_transform`` part (lss_aspp_official or uvtr_official) -> official ``input_proj.*`` + ``depth_net.*``."""
    layout = view_transform_layout(sd)
    if layout is None:
        raise ValueError(f"part 'view_transform': keys {sorted(sd)[:2]} are neither view_transform=lss_aspp_official "
                         "nor uvtr_official (no official counterpart)")
    aspp = _aspp_indices(sd, r"depth_net\.depth\.(\d+)\.branches\..+")
    out: dict[str, torch.Tensor] = {}
    for key, t in sd.items():
        name = _view_transform_key_to_official(key, layout, aspp)
        if name is None:
            raise ValueError(f"view_transform key {key}: no counterpart in the official {VIEW_TRANSFORM_LAYOUTS[layout]}"
                             + (" (volume convs are not converted)" if key.startswith("convs.") else ""))
        t = t.detach().clone()
        out[name] = t
        if key == "depth_net.reduce.0.weight":
            out["depth_net.reduce_conv.0.bias"] = torch.zeros(t.shape[0], dtype=t.dtype)
        if name.endswith("global_avg_pool.2.bias"):  # the identity BN: weight 1, mean 0, var + eps = 1
            q = name[: -len("bias")]
            out |= {q + "weight": torch.ones_like(t), q + "running_mean": torch.zeros_like(t),
                    q + "running_var": torch.full_like(t, 1.0 - BN_EPS), q + "num_batches_tracked": torch.tensor(0)}
    return out


def _view_transform_key_to_official(key: str, layout: str, aspp: set[int]) -> str | None:
    """Inverse of :func:`_view_transform_key` (the pooled branch's bias names the BN bias; the rest is added)."""
    if layout == "uvtr_official":
        m = re.fullmatch(r"(level_proj|depth_net)\.(weight|bias)", key)
        return None if m is None else f"{'input_proj' if m[1] == 'level_proj' else 'depth_net'}.{m[2]}"
    m = re.fullmatch(r"depth_net\.input_proj\.(weight|bias)", key)
    if m:
        return f"input_proj.{m[1]}"
    m = re.fullmatch(r"depth_net\.reduce\.(0\.weight|1\..+)", key)
    if m:
        return f"depth_net.reduce_conv.{m[1]}"
    m = re.fullmatch(r"depth_net\.depth\.(\d+)\.(.+)", key)
    if m is None:
        return None
    q, rest = f"depth_net.depth_conv.{m[1]}.", m[2]
    if int(m[1]) in aspp:
        rules: list[tuple[str, Callable[[re.Match], str]]] = [
            (r"branches\.(\d+)\.0\.weight", lambda r: f"aspp{int(r[1]) + 1}.atrous_conv.weight"),
            (r"branches\.(\d+)\.1\.(.+)", lambda r: f"aspp{int(r[1]) + 1}.bn.{r[2]}"),
            (r"pool\.1\.weight", lambda r: "global_avg_pool.1.weight"),
            (r"pool\.1\.bias", lambda r: "global_avg_pool.2.bias"),
            (r"fuse\.0\.weight", lambda r: "conv1.weight"),
            (r"fuse\.1\.(.+)", lambda r: f"bn1.{r[1]}"),
        ]
    else:
        rules = [(r"conv1\.0\.weight", lambda r: "conv1.weight"), (r"conv1\.1\.(.+)", lambda r: f"bn1.{r[1]}"),
                 (r"(conv2\.weight|bn2\..+|weight|bias)", lambda r: r[1])]
    for pattern, fn in rules:
        r = re.fullmatch(pattern, rest)
        if r:
            return q + fn(r)
    return None
