"""FCOS3D-style monocular 3D detection pretext (Wang et al., "FCOS3D: Fully Convolutional One-Stage Monocular 3D
Object Detection", ICCVW 2021): the supervised init that a monocular 3D detector gives a camera backbone (the
paper's Table 3 "FCOS3D" row), on single camera images of the synthetic world.

Kept from FCOS3D (mmdet3d ``FCOSMono3DHead``): a dense head over image locations (location (i, j) of a stride-s map
sits at pixel (j s + s / 2, i s + s / 2)); positives by *center sampling* around the **projected 3D centre** (a
location is positive for an object when it lies within ``radius`` x s of the projected centre in x and in y, radius
1.5), ambiguities resolved by the **nearest projected centre**; separate classification and regression towers
(GroupNorm + ReLU); sigmoid focal loss (alpha 0.25, gamma 2) on the class logits normalised by (positives + images);
FCOS3D's 2D-gaussian centerness target exp(-alpha_c ||offset|| / (sqrt(2) radius s)), alpha_c 2.5, BCE on the
positives; per positive, the 2D offset from the location to the projected centre (in strides), depth, 3D size and
yaw, L1 averaged over the positives.

Simplified: one level (stride 8, the backbone's four levels fused FPN-like onto it) instead of FPN P3-P7 with
per-level regression ranges and learnable scales; depth and size as logs (L1 in log space) instead of exp-decoded
metric values under smooth L1; yaw as (sin, cos) of the camera-frame heading instead of sin-difference plus two
direction bins; no velocity (not observable from one image) and no attribute head; two tower convs instead of four.

Frames: boxes come in the LiDAR frame (x, y, z, l, w, h, yaw, vx, vy; centre of the box, yaw about +z from +x) with
the camera's lidar2img (K [R|t], 4 x 4) and cam2lidar (OpenCV camera: x right, y down, z forward).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from unipad.heads.image_pretext import _check_levels
from unipad.losses.detection import sigmoid_focal_loss

CODES = ("offset_x", "offset_y", "log_depth", "log_l", "log_w", "log_h", "sin_yaw", "cos_yaw")
TERMS = {"offset": slice(0, 2), "log_depth": slice(2, 3), "log_size": slice(3, 6), "yaw": slice(6, 8)}  # code groups


def camera_objects(boxes: torch.Tensor, labels: torch.Tensor, lidar2img: torch.Tensor, cam2lidar: torch.Tensor,
                   image_hw: Sequence[int], min_depth: float = 0.5) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The objects of one camera: boxes whose centre is ``min_depth`` m or more in front of it and projects inside
    the image.

    Args:
        boxes: [M, 9] LiDAR frame; labels: [M] long.
        lidar2img: [4, 4]; cam2lidar: [4, 4] (OpenCV camera).
        image_hw: (H, W) of the unpadded image.
    Returns:
        centres [M', 2] projected centre (u, v) in pixels; codes [M', 6] (log depth, log l, log w, log h,
        sin yaw_cam, cos yaw_cam), yaw_cam = atan2(-d_z, d_x) of the heading d in the camera frame (KITTI's
        rotation_y); labels [M'].
    """
    if boxes.dim() != 2 or boxes.shape[-1] != 9 or labels.shape != boxes.shape[:1]:
        raise ValueError(f"camera_objects: boxes {list(boxes.shape)} / labels {list(labels.shape)}: expected [M, 9] "
                         "and [M]")
    centre = torch.cat([boxes[:, :3], boxes.new_ones(len(boxes), 1)], 1) @ lidar2img.to(boxes).T  # [M, 4]
    depth = centre[:, 2]
    uv = centre[:, :2] / depth.clamp_min(1e-6)[:, None]
    H, W = int(image_hw[0]), int(image_hw[1])
    keep = (depth >= min_depth) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    heading = torch.stack([boxes[:, 6].cos(), boxes[:, 6].sin(), torch.zeros_like(boxes[:, 6])], 1)
    d = heading @ cam2lidar[:3, :3].to(boxes)  # rows: R^T heading (LiDAR -> camera rotation)
    yaw = torch.atan2(-d[:, 2], d[:, 0])
    codes = torch.stack([depth.clamp_min(1e-6).log(), *boxes[:, 3:6].clamp_min(1e-3).log().unbind(1),
                         yaw.sin(), yaw.cos()], 1)
    return uv[keep], codes[keep], labels[keep]


@dataclass
class Mono3DTargets:
    """Per-location targets of a batch (L = h * w locations, row-major).

    Attributes:
        labels: [B, L] long class 0..K-1, K = background.
        codes: [B, L, 8] regression targets (``CODES``; zero at negatives).
        centerness: [B, L] FCOS3D centerness in (0, 1] (zero at negatives).
    """

    labels: torch.Tensor
    codes: torch.Tensor
    centerness: torch.Tensor


def assign_targets(objects: Sequence[tuple[torch.Tensor, torch.Tensor, torch.Tensor]], feature_hw: Sequence[int],
                   stride: int, num_classes: int, radius: float = 1.5, centerness_alpha: float = 2.5) -> Mono3DTargets:
    """FCOS3D's center-sampling assignment on one stride-``stride`` map.

    Args:
        objects: per image, ``camera_objects``' (centres [M, 2] px, codes [M, 6], labels [M]).
        feature_hw: (h, w) of the map.
    """
    h, w = int(feature_hw[0]), int(feature_hw[1])
    ref = objects[0][0] if objects else torch.zeros(0)
    ys, xs = torch.meshgrid(torch.arange(h, device=ref.device), torch.arange(w, device=ref.device), indexing="ij")
    loc = torch.stack([xs, ys], -1).reshape(-1, 2).to(torch.float32) * stride + stride / 2  # [L, 2] (x, y) px
    reach = radius * stride
    labels, codes, centerness = [], [], []
    for centres, codes3d, lab in objects:
        n = len(loc)
        lab_map = torch.full((n,), num_classes, dtype=torch.long, device=loc.device)
        code_map = loc.new_zeros(n, len(CODES))
        ctr_map = loc.new_zeros(n)
        if len(centres):
            if int(lab.min()) < 0 or int(lab.max()) >= num_classes:
                raise ValueError(f"assign_targets: box labels in [{int(lab.min())}, {int(lab.max())}], expected "
                                 f"0..{num_classes - 1}")
            off = centres.to(loc)[None] - loc[:, None]  # [L, M, 2] location -> projected centre
            dist = off.norm(dim=-1)
            dist = torch.where((off.abs() < reach).all(-1), dist, torch.full_like(dist, math.inf))
            best, idx = dist.min(1)
            pos = torch.isfinite(best)
            lab_map[pos] = lab[idx[pos]]
            code_map[pos] = torch.cat([off[pos, idx[pos]] / stride, codes3d.to(loc)[idx[pos]]], 1)
            ctr_map[pos] = torch.exp(-centerness_alpha * best[pos] / (math.sqrt(2.0) * reach))
        labels.append(lab_map)
        codes.append(code_map)
        centerness.append(ctr_map)
    return Mono3DTargets(torch.stack(labels), torch.stack(codes), torch.stack(centerness))


def mono3d_losses(cls_logits: torch.Tensor, reg: torch.Tensor, targets: Mono3DTargets,
                  code_weights: Sequence[float] | None = None) -> dict[str, torch.Tensor]:
    """FCOS3D's loss terms (unweighted).

    Args:
        cls_logits: [B, K, h, w]; reg: [B, 9, h, w] (centerness logit, then the 8 ``CODES``).
        targets: ``assign_targets`` on the same (h, w).
        code_weights: 8 weights of the codes' L1 (default 1).
    Returns:
        cls (focal sum / (positives + B)), centerness (BCE mean over positives), offset / log_depth / log_size / yaw (L1
        summed over the group's codes, averaged over positives; 0 without a positive).
    """
    B, K = cls_logits.shape[:2]
    if reg.shape[:2] != (B, 1 + len(CODES)) or reg.shape[2:] != cls_logits.shape[2:]:
        raise ValueError(f"mono3d_losses: reg {list(reg.shape)}: expected [{B}, {1 + len(CODES)}, "
                         f"{', '.join(map(str, cls_logits.shape[2:]))}]")
    if targets.labels.shape != (B, cls_logits.shape[2] * cls_logits.shape[3]):
        raise ValueError(f"mono3d_losses: targets {list(targets.labels.shape)} vs logits {list(cls_logits.shape)}")
    w = reg.new_ones(len(CODES)) if code_weights is None else torch.as_tensor(list(code_weights)).to(reg)
    if w.numel() != len(CODES):
        raise ValueError(f"code_weights: expected {len(CODES)} values {list(CODES)}, got {w.numel()}")
    logits = cls_logits.flatten(2).transpose(1, 2).reshape(-1, K)  # [B L, K]
    labels = targets.labels.reshape(-1)
    pos = labels < K
    n_pos = int(pos.sum())
    out = {"cls": sigmoid_focal_loss(logits, labels) / (n_pos + B)}
    flat = reg.flatten(2).transpose(1, 2).reshape(-1, reg.shape[1])[pos]  # [P, 9]
    ctr = targets.centerness.reshape(-1)[pos]
    keep_graph = reg.sum() * 0.0  # a batch without a positive still backpropagates
    out["centerness"] = (F.binary_cross_entropy_with_logits(flat[:, 0], ctr, reduction="sum") / max(n_pos, 1)
                         + keep_graph)
    l1 = (flat[:, 1:] - targets.codes.reshape(-1, len(CODES))[pos]).abs() * w  # [P, 8]
    for name, cols in TERMS.items():
        out[name] = l1[:, cols].sum() / max(n_pos, 1) + keep_graph
    return out


def _gn(width: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(32, width), width)  # FCOS3D's 32 groups where the width allows


class Mono3DPretext(nn.Module):
    """FCOS3D-style dense head on the fused stride-8 map, with its target assignment and loss.

    Args:
        in_channels: the backbone's channels at strides 4, 8, 16, 32.
        num_classes: K detection classes (10, ``DETECTION_CLASSES``).
        width: the neck's and towers' width.
        tower_convs: 3x3 conv + GN + ReLU layers per tower (FCOS3D: 4).
        level: the backbone level the head runs at (1 = stride 8).
        radius, centerness_alpha: FCOS3D's center-sampling radius (strides) and centerness alpha.
        min_depth: objects whose centre is nearer than this (m, camera z) are not targets.
        code_weights: 8 L1 weights (``CODES``; default 1).
        loss_weights: weight of each term (cls, centerness, offset, log_depth, log_size, yaw; default 1).
    """

    mask = None  # supervised: the encoder sees whole images

    def __init__(self, in_channels: Sequence[int], num_classes: int = 10, width: int = 64, tower_convs: int = 2,
                 level: int = 1, radius: float = 1.5, centerness_alpha: float = 2.5, min_depth: float = 0.5,
                 code_weights: Sequence[float] | None = None, loss_weights: dict[str, float] | None = None):
        super().__init__()
        self.in_channels = [int(c) for c in in_channels]
        self.num_classes, self.level = int(num_classes), int(level)
        if self.num_classes < 1:
            raise ValueError(f"Mono3DPretext: num_classes={num_classes}: expected >= 1")
        if not 0 <= self.level < len(self.in_channels):
            raise ValueError(f"Mono3DPretext: level={level}: expected 0..{len(self.in_channels) - 1}")
        self.radius, self.centerness_alpha, self.min_depth = float(radius), float(centerness_alpha), float(min_depth)
        self.code_weights = None if code_weights is None else [float(v) for v in code_weights]
        if self.code_weights is not None and len(self.code_weights) != len(CODES):
            raise ValueError(f"Mono3DPretext: code_weights: expected {len(CODES)} values {list(CODES)}, got "
                             f"{len(self.code_weights)}")
        terms = ("cls", "centerness", *TERMS)
        self.loss_weights = {t: 1.0 for t in terms}
        unknown = set(loss_weights or {}) - set(terms)
        if unknown:
            raise ValueError(f"Mono3DPretext: loss_weights: unknown terms {sorted(unknown)}, expected {list(terms)}")
        self.loss_weights.update({k: float(v) for k, v in (loss_weights or {}).items()})
        self.lateral = nn.ModuleList(nn.Conv2d(c, width, 1) for c in self.in_channels)
        self.fuse = nn.Sequential(nn.Conv2d(width, width, 3, padding=1, bias=False), _gn(width), nn.ReLU(inplace=True))

        def tower() -> nn.Sequential:
            return nn.Sequential(*[m for _ in range(int(tower_convs)) for m in
                                   (nn.Conv2d(width, width, 3, padding=1, bias=False), _gn(width), nn.ReLU(inplace=True))])

        self.cls_tower, self.reg_tower = tower(), tower()
        self.cls = nn.Conv2d(width, self.num_classes, 3, padding=1)
        self.reg = nn.Conv2d(width, 1 + len(CODES), 3, padding=1)  # centerness on the regression branch (FCOS3D)
        nn.init.normal_(self.cls.weight, std=0.01)
        nn.init.constant_(self.cls.bias, -math.log((1 - 0.01) / 0.01))  # focal-loss prior 0.01 (RetinaNet)
        nn.init.normal_(self.reg.weight, std=0.01)
        nn.init.zeros_(self.reg.bias)

    def head(self, levels: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(class logits [B, K, h, w], regression [B, 9, h, w]) at the head's level."""
        _check_levels(levels, self.in_channels, "Mono3DPretext")
        size = levels[self.level].shape[-2:]
        x = 0
        for i, (lat, lv) in enumerate(zip(self.lateral, levels)):
            y = lat(lv)
            if i < self.level:  # finer: average-pool down
                y = F.adaptive_avg_pool2d(y, size)
            elif i > self.level:  # coarser: bilinear up
                y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
            x = x + y
        x = self.fuse(x)
        return self.cls(self.cls_tower(x)), self.reg(self.reg_tower(x))

    def forward(self, levels: Sequence[torch.Tensor], images: torch.Tensor, boxes: Sequence[torch.Tensor] | None = None,
                box_labels: Sequence[torch.Tensor] | None = None, lidar2img: torch.Tensor | None = None,
                cam2lidar: torch.Tensor | None = None, image_hw: Sequence[int] | None = None) -> dict[str, torch.Tensor]:
        """Args: levels of the images; images [B, 3, Hp, Wp] (padded); per image boxes [M_b, 9] (LiDAR frame) and
        box_labels [M_b]; lidar2img, cam2lidar [B, 4, 4] of each image's camera; image_hw the unpadded (H, W)
        (default the padded size). Returns loss (weighted sum), each term, and cls_logits / reg."""
        B = images.shape[0]
        if not isinstance(boxes, (list, tuple)) or lidar2img is None or cam2lidar is None:
            raise ValueError("Mono3DPretext: expected a list of per-image boxes; run it as "
                             "experiment=pretrain2d_mono3d (task: Mono3DImagePretrainTask, data: Mono3DPoolDataModule)")
        if len(boxes) != B or len(box_labels) != B or lidar2img.shape != (B, 4, 4) or cam2lidar.shape != (B, 4, 4):
            raise ValueError(f"Mono3DPretext: expected {B} boxes / box_labels and lidar2img / cam2lidar [{B}, 4, 4], "
                             f"got {len(boxes)} / {len(box_labels)} / {list(lidar2img.shape)} / {list(cam2lidar.shape)}")
        cls_logits, reg = self.head(levels)
        stride = images.shape[-1] // cls_logits.shape[-1]
        hw = tuple(images.shape[-2:]) if image_hw is None else tuple(image_hw)
        objects = [camera_objects(b, lab, l2i, c2l, hw, self.min_depth)
                   for b, lab, l2i, c2l in zip(boxes, box_labels, lidar2img, cam2lidar)]
        targets = assign_targets(objects, cls_logits.shape[-2:], stride, self.num_classes, self.radius,
                                 self.centerness_alpha)
        terms = mono3d_losses(cls_logits, reg, targets, self.code_weights)
        loss = sum(self.loss_weights[k] * v for k, v in terms.items())
        return {"loss": loss, **{f"loss_{k}": v for k, v in terms.items()}, "cls_logits": cls_logits, "reg": reg,
                "positives": (targets.labels < self.num_classes).sum()}


__all__ = ["CODES", "Mono3DPretext", "Mono3DTargets", "assign_targets", "camera_objects", "mono3d_losses"]
