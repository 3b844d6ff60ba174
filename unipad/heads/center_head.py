"""Center-based 3D detection head on the BEV collapse of the unified volume (CenterPoint style).

Pipeline: volume [B, C, Z, Y, X] -> ``BEVNeck`` (flatten Z into channels, a few 2D convs; part of the
head) -> ``CenterHead``: a shared conv, then per task group (e.g. [car], [truck, construction_vehicle], ...)
separate sub-heads for the class heatmap and the regression codes (offset 2, height 1,
log size 3, yaw sin/cos 2, velocity 2; see ``unipad.boxes.coder``).

All sub-heads of all groups run as one stacked first conv and grouped later convs, which is
exactly equivalent to separate conv stacks (each group only sees its own channels) but runs
as three convolutions instead of dozens. The BEV convs run on channels-last (NHWC) activations: the
same values (to float rounding), 1.4-1.5x faster forward + backward on CPU for the head's wide first conv
and grouped output conv (docs/benchmarks.md, "Channels-last BEV head").
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from unipad.boxes.coder import CODE_SIZE, CenterBoxCoder, centre_range, centres_inside
from unipad.boxes.targets import CenterTargetAssigner
from unipad.data.classes import DET_INDEX, DETECTION_CLASSES
from unipad.geometry import VolumeGrid
from unipad.heads.base import Detections
from unipad.losses.detection import detection_losses
from unipad.types import VoxelVolume

# The six CenterPoint task groups for nuScenes.
DEFAULT_TASKS: tuple[tuple[str, ...], ...] = (
    ("car",),
    ("truck", "construction_vehicle"),
    ("bus", "trailer"),
    ("barrier",),
    ("motorcycle", "bicycle"),
    ("pedestrian", "traffic_cone"),
)
# regression sub-heads, in code order
REGRESSION_HEADS: tuple[tuple[str, int], ...] = (("offset", 2), ("height", 1), ("size", 3), ("yaw", 2), ("velocity", 2))


def conv_bn_relu(cin: int, cout: int, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, groups=groups, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class BEVNeck(nn.Module):
    """Collapse the volume's height into channels and refine the BEV map with 2D convs.

    Args:
        grid: the unified grid (gives Z).
        volume_channels: C of the incoming volume [B, C, Z, Y, X].
        out_channels: BEV channels handed to the head.
        num_layers: conv3x3 + BN + ReLU blocks (>= 1), stride 1 (the head's cells are the volume's voxels).
    """

    def __init__(self, grid: VolumeGrid, volume_channels: int, out_channels: int = 64, num_layers: int = 2):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"bev_neck.num_layers={num_layers}: expected >= 1")
        self.grid = grid
        Z = grid.shape_zyx[0]
        self.in_channels = int(volume_channels) * Z
        layers = [conv_bn_relu(self.in_channels if i == 0 else out_channels, out_channels) for i in range(num_layers)]
        self.layers = nn.Sequential(*layers)
        self.out_channels = int(out_channels)

    def forward(self, volume: VoxelVolume) -> torch.Tensor:
        """volume [B, C, Z, Y, X] -> BEV features [B, out_channels, Y, X] (channel index = c * Z + z)."""
        f = volume.features
        if f.shape[1] * f.shape[2] != self.in_channels:
            raise ValueError(f"bev_neck: volume has C*Z = {f.shape[1]}*{f.shape[2]}, expected {self.in_channels}")
        return self.layers(f.flatten(1, 2).contiguous(memory_format=torch.channels_last))


@dataclass
class HeadOutput:
    """Raw head maps.

    Attributes:
        heatmap: [B, 10, Y, X] class logits (``DETECTION_CLASSES`` order).
        codes: [B, T, 10, Y, X] regression codes of each task group.
    """

    heatmap: torch.Tensor
    codes: torch.Tensor


class CenterHead(nn.Module):
    """Class heatmaps + box regression per task group, with target assignment, losses and decoding.

    Args:
        in_channels: BEV channels from the neck.
        bev_neck: volume -> BEV map (``BEVNeck``); None = the head is called with BEV maps.
        coder: box coder on the BEV grid.
        assigner: heatmap/regression target assignment.
        tasks: class-name groups; every detection class exactly once.
        shared_channels: channels of the shared conv.
        head_channels: hidden channels of each sub-head.
        head_layers: conv layers per sub-head (>= 2: hidden convs, then the output conv).
        init_bias: initial heatmap logit (-2.19 = prior 0.1, CenterNet).
        code_weights: L1 weight per regression code (10).
        focal_alpha, focal_beta: gaussian focal loss exponents.
        nms: ``boxes.nms.CircleNMS`` / ``RotatedNMS`` (or any (boxes, scores, labels) -> kept indices), or None.
        top_k: candidates taken from the heatmaps per frame before thresholding.
        score_threshold: boxes below this score are dropped.
        max_boxes: at most this many boxes per frame after NMS (the devkit allows 500).
        peak_kernel: > 0: keep only local maxima of the heatmap in a k x k window before top-K
            (CenterNet's max-pool NMS); 0 = off.
        post_center_range: (x0, y0, z0, x1, y1, z1) boxes must lie in; None = anywhere.
        loss_weights: {"heatmap", "bbox"} weights of the two losses (CenterPoint: 1 and 0.25).
    """

    def __init__(
        self,
        in_channels: int,
        coder: CenterBoxCoder,
        assigner: CenterTargetAssigner,
        tasks: Sequence[Sequence[str]] = DEFAULT_TASKS,
        shared_channels: int = 64,
        head_channels: int = 64,
        head_layers: int = 2,
        init_bias: float = -2.19,
        code_weights: Sequence[float] = (1, 1, 1, 1, 1, 1, 1, 1, 0.2, 0.2),
        focal_alpha: float = 2.0,
        focal_beta: float = 4.0,
        nms: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
        top_k: int = 500,
        score_threshold: float = 0.1,
        max_boxes: int = 500,
        peak_kernel: int = 0,
        post_center_range: Sequence[float] | None = None,
        loss_weights: dict[str, float] | None = None,
        bev_neck: BEVNeck | None = None,
    ):
        super().__init__()
        self.bev_neck = bev_neck
        self.loss_weights = {"heatmap": 1.0, "bbox": 0.25, **{k: float(v) for k, v in (loss_weights or {}).items()}}
        if set(self.loss_weights) != {"heatmap", "bbox"} or min(self.loss_weights.values()) < 0:
            raise ValueError(f"head.loss_weights={loss_weights}: expected non-negative heatmap and bbox weights")
        tasks = [tuple(str(c) for c in t) for t in tasks]
        flat = [c for t in tasks for c in t]
        unknown = sorted(set(flat) - set(DETECTION_CLASSES))
        if unknown:
            raise ValueError(f"head.tasks: unknown class(es) {unknown}; expected names from {DETECTION_CLASSES}")
        if sorted(flat) != sorted(DETECTION_CLASSES):
            missing = sorted(set(DETECTION_CLASSES) - set(flat))
            dup = sorted({c for c in flat if flat.count(c) > 1})
            raise ValueError(f"head.tasks: every class exactly once (missing {missing}, repeated {dup})")
        if head_layers < 2:
            raise ValueError(f"head.head_layers={head_layers}: expected >= 2 (hidden conv + output conv)")
        if len(code_weights) != CODE_SIZE:
            raise ValueError(f"head.code_weights: expected {CODE_SIZE} values, got {len(code_weights)}")
        if not 0.0 <= score_threshold < 1.0:
            raise ValueError(f"head.score_threshold={score_threshold}: expected a value in [0, 1)")
        if top_k < 1 or max_boxes < 1:
            raise ValueError(f"head.top_k={top_k}, head.max_boxes={max_boxes}: expected >= 1")
        if peak_kernel < 0 or (peak_kernel and peak_kernel % 2 == 0):
            raise ValueError(f"head.peak_kernel={peak_kernel}: expected 0 (off) or an odd window size")
        self.tasks = tasks
        self.coder = coder
        self.assigner = assigner
        self.nms = nms
        self.top_k, self.max_boxes = int(top_k), int(max_boxes)
        self.score_threshold = float(score_threshold)
        self.peak_kernel = int(peak_kernel)
        self.post_center_range = centre_range(post_center_range)
        self.code_weights = [float(w) for w in code_weights]
        self.focal_alpha, self.focal_beta = float(focal_alpha), float(focal_beta)

        # sub-heads: per task, the heatmap then the regression heads
        sub: list[tuple[int, str, int]] = []  # (task, name, channels)
        for t, names in enumerate(tasks):
            sub.append((t, "heatmap", len(names)))
            sub += [(t, name, n) for name, n in REGRESSION_HEADS]
        S = len(sub)
        # output channels per group, padded to a multiple of 8 (CPU conv kernels are much faster then)
        P = -(-max(n for _, _, n in sub) // 8) * 8
        self.num_subheads, self.group_out = S, P
        self.shared = conv_bn_relu(in_channels, shared_channels)
        hidden = [conv_bn_relu(shared_channels, S * head_channels)]
        hidden += [conv_bn_relu(S * head_channels, S * head_channels, groups=S) for _ in range(head_layers - 2)]
        self.hidden = nn.Sequential(*hidden)
        self.out = nn.Conv2d(S * head_channels, S * P, 3, padding=1, groups=S, bias=True)

        # output channel of every class logit and of every (task, code)
        heat_idx = [0] * len(DETECTION_CLASSES)
        code_idx = [[0] * CODE_SIZE for _ in tasks]
        fill = [0] * len(tasks)
        class_to_task = [0] * len(DETECTION_CLASSES)
        for s, (t, name, n) in enumerate(sub):
            for j in range(n):
                ch = s * P + j
                if name == "heatmap":
                    heat_idx[DET_INDEX[tasks[t][j]]] = ch
                    class_to_task[DET_INDEX[tasks[t][j]]] = t
                else:
                    code_idx[t][fill[t]] = ch
                    fill[t] += 1
        self.register_buffer("heat_idx", torch.tensor(heat_idx), persistent=False)
        self.register_buffer("code_idx", torch.tensor(code_idx).flatten(), persistent=False)
        self.register_buffer("class_to_task", torch.tensor(class_to_task), persistent=False)
        with torch.no_grad():
            self.out.bias.zero_()
            self.out.bias[self.heat_idx] = float(init_bias)

    @property
    def num_tasks(self) -> int:
        return len(self.tasks)

    def forward(self, volume: VoxelVolume | torch.Tensor, boxes=None, labels=None) -> HeadOutput:
        """Volume [B, C, Z, Y, X] (through ``bev_neck``) or BEV features [B, C, Y, X] -> heatmap logits
        [B, 10, Y, X] and codes [B, T, 10, Y, X]; ``boxes`` / ``labels`` are not used (no denoising)."""
        if isinstance(volume, VoxelVolume):
            if self.bev_neck is None:
                raise ValueError("head: given a volume but built without bev_neck")
            bev = self.bev_neck(volume)
        else:
            bev = volume
        if tuple(bev.shape[-2:]) != self.coder.shape_yx:
            raise ValueError(f"head: BEV map {tuple(bev.shape[-2:])} does not match the coder's grid {self.coder.shape_yx}")
        y = self.out(self.hidden(self.shared(bev.contiguous(memory_format=torch.channels_last))))
        B, _, H, W = y.shape
        heat = y.index_select(1, self.heat_idx)
        codes = y.index_select(1, self.code_idx).view(B, self.num_tasks, CODE_SIZE, H, W)
        return HeadOutput(heat, codes)

    def loss(self, out: HeadOutput, boxes: Sequence[torch.Tensor], labels: Sequence[torch.Tensor]) -> dict[str, torch.Tensor]:
        """Weighted {"heatmap", "bbox"} losses against B frames of boxes [M_b, 9] / labels [M_b]."""
        targets = self.assigner(boxes, labels)
        terms = detection_losses(out.heatmap, out.codes, targets, self.class_to_task.tolist(), self.code_weights,
                                 self.focal_alpha, self.focal_beta)
        return {k: self.loss_weights[k] * v for k, v in terms.items()}

    @torch.no_grad()
    def decode(self, out: HeadOutput) -> list[Detections]:
        """Top-K peaks -> boxes, score threshold, range filter, NMS, ``max_boxes``; one ``Detections`` per frame."""
        heat = out.heatmap.float().sigmoid()
        B, C, Y, X = heat.shape
        if self.peak_kernel:
            k = self.peak_kernel
            peak = nn.functional.max_pool2d(heat, k, 1, k // 2)
            heat = heat * (peak == heat)
        K = min(self.top_k, C * Y * X)
        scores, idx = heat.flatten(1).topk(K, dim=1)  # [B, K]
        labels = torch.div(idx, Y * X, rounding_mode="floor")
        cell = idx % (Y * X)
        task = self.class_to_task[labels]
        flat = out.codes.float().flatten(3)  # [B, T, 10, YX]
        b = torch.arange(B, device=heat.device)[:, None].expand(B, K)
        codes = flat[b, task, :, cell]  # [B, K, 10]
        boxes = self.coder.decode(self.coder.unflatten(cell), codes)
        keep = scores >= self.score_threshold
        if self.post_center_range is not None:
            keep &= centres_inside(boxes, self.post_center_range)
        results = []
        for i in range(B):  # NMS is greedy per frame; everything above is batched
            bx, sc, lb = boxes[i][keep[i]], scores[i][keep[i]], labels[i][keep[i]]
            if self.nms is not None and len(sc):
                kept = self.nms(bx, sc, lb)
                bx, sc, lb = bx[kept], sc[kept], lb[kept]
            order = sc.argsort(descending=True)[: self.max_boxes]
            results.append(Detections(bx[order], sc[order], lb[order]))
        return results
