"""The paper's downstream detector: UVTR's query head on the unified volume, with denoising queries.

``num_queries`` learned reference points (unit cube over the volume, stored as logits) go through
``num_layers`` decoder layers, each

    self-attention (queries + position) -> norm -> cross-attention on the volume -> norm -> FFN -> norm

where the cross-attention samples the volume [B, C, Z, Y, X] trilinearly at the reference point (a
BEV map [B, C, Y, X] bilinearly), scales the sample by a sigmoid weight from the query, projects it
and adds it to the query with an MLP encoding of the reference point. After every layer its own
class / box / IoU branches predict; the box branch's centre update refines the reference points of
the next layer (detached). Every layer is trained (auxiliary losses), the last one is decoded.

Training: per frame and layer, Hungarian matching (``boxes.hungarian``) of the queries to the boxes;
focal loss on the classes (matched queries get their box's class, the rest background), L1 on the
box codes (``boxes.query_coder``) and L1 on the IoU prediction of the matched queries (target: the
3D IoU of the predicted and true box, mapped to [-1, 1]). Denoising (the official DN head): the
ground-truth centres, jittered inside their box (``dn_noise_scale`` x half size), are added as extra
queries in ``dn_groups`` copies; a copy whose jitter leaves ``dn_split`` of the box (norm of the
unit jitter) must predict background. An attention mask keeps the matching queries from seeing the
denoising queries and the copies from seeing each other. Their losses need no matching.

Inference: no NMS. The top ``max_boxes`` (query, class) pairs by score = class probability^(1-p) x
predicted IoU^p (p = ``iou_score_power``; official 0.5), centres kept inside ``post_center_range``.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from unipad.boxes.coder import centre_range, centres_inside
from unipad.boxes.hungarian import HungarianAssigner
from unipad.boxes.iou import paired_iou_3d
from unipad.boxes.query_coder import CENTRE_DIMS, QUERY_CODE_SIZE, QueryBoxCoder
from unipad.data.classes import DETECTION_CLASSES
from unipad.heads.base import Detections
from unipad.losses.detection import sigmoid_focal_loss
from unipad.types import VoxelVolume

NUM_CLASSES = len(DETECTION_CLASSES)
LOSS_TERMS = ("cls", "bbox", "iou")
CENTRE = list(CENTRE_DIMS)


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(0, 1)
    return torch.log(x.clamp_min(eps) / (1 - x).clamp_min(eps))


def sample_volume(volume: torch.Tensor, unit: torch.Tensor) -> torch.Tensor:
    """Features at unit-cube points: volume [B, C, Z, Y, X] (trilinear) or BEV [B, C, Y, X] (bilinear, x and y
    of the points), unit [B, Q, 3] (x, y, z) in [0, 1] over the volume's extent -> [B, Q, C].

    0 and 1 are the outer faces of the first and last voxels (``align_corners=False``), so unit
    coordinates map linearly onto the grid's metric range; outside the volume the features are zero.
    """
    g = unit * 2 - 1
    if volume.ndim == 5:
        s = F.grid_sample(volume, g[:, None, None], mode="bilinear", padding_mode="zeros", align_corners=False)
        return s[:, :, 0, 0].transpose(1, 2)
    if volume.ndim == 4:
        s = F.grid_sample(volume, g[:, None, :, :2], mode="bilinear", padding_mode="zeros", align_corners=False)
        return s[:, :, 0].transpose(1, 2)
    raise ValueError(f"head: expected a volume [B, C, Z, Y, X] or a BEV map [B, C, Y, X], got {list(volume.shape)}")


class VolumeCrossAttention(nn.Module):
    """One sample of the volume per query at its reference point (UVTR's cross-attention).

    out = dropout(proj(sample(volume, sigmoid(ref)) * sigmoid(w . (query + pos)))) + query + pos_mlp(ref)

    Args:
        volume_channels: C of the volume.
        embed_dims: query width E.
        dropout: on the projected sample.
    """

    def __init__(self, volume_channels: int, embed_dims: int, dropout: float = 0.1):
        super().__init__()
        self.attention_weight = nn.Linear(embed_dims, 1)
        self.output_proj = nn.Linear(volume_channels, embed_dims)
        self.position_encoder = nn.Sequential(
            nn.Linear(3, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(inplace=True))
        self.dropout = nn.Dropout(dropout)
        nn.init.zeros_(self.attention_weight.weight)  # every sample starts at weight 0.5
        nn.init.zeros_(self.attention_weight.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, ref_logits: torch.Tensor,
                volume: torch.Tensor) -> torch.Tensor:
        """query, query_pos [B, Q, E], ref_logits [B, Q, 3] (inverse sigmoid of unit points) -> [B, Q, E]."""
        weight = self.attention_weight(query + query_pos).sigmoid()
        sample = sample_volume(volume, ref_logits.sigmoid()) * weight
        return self.dropout(self.output_proj(sample)) + query + self.position_encoder(ref_logits)


class QueryDecoderLayer(nn.Module):
    """self-attention -> norm -> volume cross-attention -> norm -> FFN -> norm (post-norm, residuals)."""

    def __init__(self, volume_channels: int, embed_dims: int, num_heads: int, ffn_channels: int, dropout: float,
                 attn_dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=attn_dropout, batch_first=True)
        self.self_drop = nn.Dropout(dropout)
        self.cross_attn = VolumeCrossAttention(volume_channels, embed_dims, dropout)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_channels), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 nn.Linear(ffn_channels, embed_dims), nn.Dropout(dropout))
        self.norms = nn.ModuleList(nn.LayerNorm(embed_dims) for _ in range(3))

    def forward(self, query, query_pos, ref_logits, volume, attn_mask=None):
        qk = query + query_pos
        x = query + self.self_drop(self.self_attn(qk, qk, query, attn_mask=attn_mask, need_weights=False)[0])
        x = self.norms[0](x)
        x = self.norms[1](self.cross_attn(x, query_pos, ref_logits, volume))
        return self.norms[2](x + self.ffn(x))


@dataclass
class Denoising:
    """The denoising queries of one training batch (the first ``pad`` queries of every frame).

    Attributes:
        pad: denoising slots per frame (= groups x the most boxes of any frame).
        batch, slot: [D] long, frame and slot of every real denoising query.
        labels: [D] long class to predict (``NUM_CLASSES`` = background: jittered too far).
        boxes: [D, 9] the true box each denoising query reconstructs.
        attn_mask: [pad + Q, pad + Q] bool, True = may not attend.
    """

    pad: int
    batch: torch.Tensor
    slot: torch.Tensor
    labels: torch.Tensor
    boxes: torch.Tensor
    attn_mask: torch.Tensor


@dataclass
class QueryHeadOutput:
    """Raw outputs of every decoder layer L for the matching queries Q (and the denoising queries P).

    Attributes:
        logits: [L, B, Q, 10] class logits (``DETECTION_CLASSES`` order).
        codes: [L, B, Q, 10] box codes (``boxes.query_coder``; metric centres).
        iou: [L, B, Q] predicted IoU in [-1, 1] (raw), or None without an IoU branch.
        dn_logits, dn_codes, dn_iou: the same for the P denoising slots, or None.
        dn: what the denoising queries reconstruct, or None.
    """

    logits: torch.Tensor
    codes: torch.Tensor
    iou: torch.Tensor | None = None
    dn_logits: torch.Tensor | None = None
    dn_codes: torch.Tensor | None = None
    dn_iou: torch.Tensor | None = None
    dn: Denoising | None = None


def _mlp(embed_dims: int, out: int, layers: int, norm: bool) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += [nn.Linear(embed_dims, embed_dims), *([nn.LayerNorm(embed_dims)] if norm else []), nn.ReLU(inplace=True)]
    return nn.Sequential(*mods, nn.Linear(embed_dims, out))


class UVTRHead(nn.Module):
    """Query-based 3D detection on the unified volume (see the module docstring).

    Args:
        volume_channels: C of the fine-tune volume [B, C, Z, Y, X].
        pc_range: (x0, y0, z0, x1, y1, z1) metres spanned by the volume (the grid's ``pc_range``).
        assigner: Hungarian matching (``boxes.hungarian.HungarianAssigner``).
        embed_dims: query width (official 256).
        num_queries: learned queries (official 900).
        num_layers: decoder layers (official 6).
        num_heads: self-attention heads (official 8).
        ffn_channels: FFN hidden width (official 512).
        dropout: on the attention outputs and in the FFN (official 0.1).
        attn_dropout: on the self-attention weights; None = ``dropout`` (official). On a CPU it is the costliest
            op of the head (a Bernoulli draw per query pair and head): the CPU preset sets 0.
        num_reg_fcs: hidden Linear layers of the class / box / IoU branches (official 2).
        code_weights: per code entry weights of the L1 loss (official [2, 2, 1, 1, 1, 1, 1, 1, 0.2, 0.2]).
        loss_weights: {"cls", "bbox", "iou"} (official 2, 0.25, 0.5; iou 0 = no IoU branch).
        focal_alpha, focal_gamma: focal loss (official 0.25, 2).
        dn_groups: denoising copies of the boxes (official 10; 0 = no denoising); fewer when
            ``num_queries`` / most boxes in a frame is smaller.
        dn_noise_scale: centre jitter in half box sizes (official 1).
        dn_split: jitters of unit norm above this must predict background (official 0.75).
        dn_weight: weight of the denoising losses relative to the matching ones (official 1).
        iou_score_power: p in score = class^(1-p) x IoU^p (official 0.5; 0 = class probability only).
        max_boxes: boxes kept per frame (official 300).
        score_threshold: boxes at or below this score are dropped (official none: 0).
        post_center_range: (x0, y0, z0, x1, y1, z1) the box centres must lie in, or None.
    """

    def __init__(
        self,
        volume_channels: int,
        pc_range: Sequence[float],
        assigner: HungarianAssigner,
        embed_dims: int = 256,
        num_queries: int = 900,
        num_layers: int = 6,
        num_heads: int = 8,
        ffn_channels: int = 512,
        dropout: float = 0.1,
        attn_dropout: float | None = None,
        num_reg_fcs: int = 2,
        code_weights: Sequence[float] = (2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2),
        loss_weights: dict[str, float] | None = None,
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        dn_groups: int = 10,
        dn_noise_scale: float = 1.0,
        dn_split: float = 0.75,
        dn_weight: float = 1.0,
        iou_score_power: float = 0.5,
        max_boxes: int = 300,
        score_threshold: float = 0.0,
        post_center_range: Sequence[float] | None = (-61.2, -61.2, -10.0, 61.2, 61.2, 10.0),
    ):
        super().__init__()
        for key, v in (("embed_dims", embed_dims), ("num_queries", num_queries), ("num_layers", num_layers),
                       ("num_heads", num_heads), ("ffn_channels", ffn_channels), ("max_boxes", max_boxes)):
            if int(v) < 1:
                raise ValueError(f"head.{key}={v}: expected >= 1")
        if embed_dims % num_heads:
            raise ValueError(f"head.embed_dims={embed_dims}: expected a multiple of head.num_heads={num_heads}")
        if len(code_weights) != QUERY_CODE_SIZE:
            raise ValueError(f"head.code_weights: expected {QUERY_CODE_SIZE} values, got {len(code_weights)}")
        weights = {"cls": 2.0, "bbox": 0.25, "iou": 0.5, **{k: float(v) for k, v in (loss_weights or {}).items()}}
        if set(weights) != set(LOSS_TERMS) or min(weights.values()) < 0:
            raise ValueError(f"head.loss_weights={loss_weights}: expected non-negative {', '.join(LOSS_TERMS)}")
        if dn_groups < 0 or dn_noise_scale < 0 or dn_split <= 0 or dn_weight < 0:
            raise ValueError(f"head: dn_groups={dn_groups}, dn_noise_scale={dn_noise_scale}, dn_split={dn_split}, "
                             f"dn_weight={dn_weight}: expected >= 0 (dn_split > 0)")
        if not 0.0 <= iou_score_power <= 1.0:
            raise ValueError(f"head.iou_score_power={iou_score_power}: expected a value in [0, 1]")
        self.coder = QueryBoxCoder(pc_range)
        self.assigner = assigner
        self.embed_dims, self.num_queries = int(embed_dims), int(num_queries)
        self.loss_weights = weights
        self.with_iou = weights["iou"] > 0
        self.code_weights = [float(w) for w in code_weights]
        self.focal_alpha, self.focal_gamma = float(focal_alpha), float(focal_gamma)
        self.dn_groups, self.dn_noise_scale = int(dn_groups), float(dn_noise_scale)
        self.dn_split, self.dn_weight = float(dn_split), float(dn_weight)
        self.iou_score_power = float(iou_score_power) if self.with_iou else 0.0
        self.max_boxes, self.score_threshold = int(max_boxes), float(score_threshold)
        self.post_center_range = centre_range(post_center_range)

        self.reference_points = nn.Embedding(self.num_queries, 3)
        self.query_embedding = nn.Sequential(nn.Linear(3, embed_dims), nn.ReLU(inplace=True),
                                             nn.Linear(embed_dims, embed_dims))
        self.layers = nn.ModuleList(
            QueryDecoderLayer(volume_channels, embed_dims, num_heads, ffn_channels, dropout,
                              dropout if attn_dropout is None else attn_dropout) for _ in range(num_layers))
        for p in self.layers.parameters():  # the official transformer init (the cross-attention's own init after)
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        for layer in self.layers:
            nn.init.zeros_(layer.cross_attn.attention_weight.weight)
            nn.init.zeros_(layer.cross_attn.attention_weight.bias)
        nn.init.uniform_(self.reference_points.weight, 0, 1)
        cls = _mlp(embed_dims, NUM_CLASSES, num_reg_fcs, norm=True)
        nn.init.constant_(cls[-1].bias, -math.log((1 - 0.01) / 0.01))  # prior probability 0.01
        # box refinement: every layer has its own branches
        self.cls_branches = nn.ModuleList(copy.deepcopy(cls) for _ in range(num_layers))
        self.reg_branches = nn.ModuleList(_mlp(embed_dims, QUERY_CODE_SIZE, num_reg_fcs, False) for _ in range(num_layers))
        self.iou_branches = (nn.ModuleList(_mlp(embed_dims, 1, num_reg_fcs, False) for _ in range(num_layers))
                             if self.with_iou else None)

    def in_range(self, boxes: Sequence[torch.Tensor], labels: Sequence[torch.Tensor]
                 ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The boxes whose BEV centre lies inside ``pc_range`` (the official ObjectRangeFilter): the reference
        points cannot leave the volume, so a box outside it can be neither matched nor reconstructed."""
        r = self.coder.pc_range
        keep = [(b[:, 0] >= r[0]) & (b[:, 0] < r[3]) & (b[:, 1] >= r[1]) & (b[:, 1] < r[4]) for b in boxes]
        return [b[k] for b, k in zip(boxes, keep)], [lab[k] for lab, k in zip(labels, keep)]

    # ----- denoising -------------------------------------------------------------------------------
    def denoising(self, boxes: Sequence[torch.Tensor], labels: Sequence[torch.Tensor]) -> tuple[torch.Tensor, Denoising] | None:
        """Unit-cube reference points [B, pad, 3] of the denoising slots and their ``Denoising`` record, or
        None when no frame has a box or denoising is off."""
        counts = [int(b.shape[0]) for b in boxes]
        most = max(counts, default=0)
        if self.dn_groups == 0 or most == 0:
            return None
        groups = min(self.dn_groups, self.num_queries // most)
        if groups == 0:
            return None
        B, dev = len(boxes), boxes[0].device
        pad = groups * most
        gt = torch.cat([b[:, :9] for b in boxes]).float()
        gl = torch.cat([lab.long() for lab in labels])
        frame = torch.cat([torch.full((n,), i, dtype=torch.long, device=dev) for i, n in enumerate(counts)])
        index = torch.cat([torch.arange(n, device=dev) for n in counts])
        gt, gl = gt.repeat(groups, 1), gl.repeat(groups)
        frame = frame.repeat(groups)
        slot = torch.cat([index + g * most for g in range(groups)])
        jitter = torch.rand(gt.shape[0], 3, device=dev) * 2 - 1  # unit jitter in [-1, 1]^3
        centre = gt[:, :3] + jitter * gt[:, 3:6] / 2 * self.dn_noise_scale
        unit = self.coder.to_unit(centre).clamp(0, 1)
        dn_labels = torch.where(jitter.norm(dim=1) > self.dn_split, torch.full_like(gl, NUM_CLASSES), gl)
        ref = torch.zeros(B, pad, 3, device=dev)
        ref[frame, slot] = unit
        T = pad + self.num_queries
        mask = torch.zeros(T, T, dtype=torch.bool, device=dev)
        mask[pad:, :pad] = True  # matching queries never see the denoising ones
        for g in range(groups):  # each copy sees itself and the matching queries only
            rows = slice(g * most, (g + 1) * most)
            mask[rows, :g * most] = True
            mask[rows, (g + 1) * most:pad] = True
        return ref, Denoising(pad, frame, slot, dn_labels, gt, mask)

    # ----- forward -----------------------------------------------------------------------------------
    def forward(self, volume: VoxelVolume | torch.Tensor, boxes: Sequence[torch.Tensor] | None = None,
                labels: Sequence[torch.Tensor] | None = None) -> QueryHeadOutput:
        """Volume [B, C, Z, Y, X] (or a BEV map [B, C, Y, X]) -> every layer's predictions; with ``boxes`` /
        ``labels`` (training) the denoising queries are added."""
        feats = volume.features if isinstance(volume, VoxelVolume) else volume
        B = feats.shape[0]
        ref = self.reference_points.weight[None].expand(B, -1, -1)
        dn = None
        if self.training and boxes is not None and labels is not None:
            made = self.denoising(*self.in_range(boxes, labels))
            if made is not None:
                dn_ref, dn = made
                ref = torch.cat([dn_ref.to(ref.dtype), ref], dim=1)
        ref_logits = inverse_sigmoid(ref)
        query_pos = self.query_embedding(ref_logits)
        query = torch.zeros_like(query_pos)
        attn_mask = None if dn is None else dn.attn_mask
        logits, codes, ious = [], [], []
        for i, layer in enumerate(self.layers):
            query = layer(query, query_pos, ref_logits, feats, attn_mask)
            delta = self.reg_branches[i](query)
            centre = delta[..., CENTRE] + ref_logits  # refined reference points, logits
            code = delta.to(centre.dtype, copy=True)  # float32 under bf16 autocast (the reference points' dtype)
            code[..., CENTRE] = self.coder.from_unit(centre.sigmoid())
            logits.append(self.cls_branches[i](query))
            codes.append(code)
            if self.iou_branches is not None:
                ious.append(self.iou_branches[i](query)[..., 0])
            ref_logits = centre.detach()
        L = torch.stack(logits), torch.stack(codes), (torch.stack(ious) if ious else None)
        if dn is None:
            return QueryHeadOutput(*L)
        p = dn.pad
        cut = [(t[:, :, p:], t[:, :, :p]) if t is not None else (None, None) for t in L]
        return QueryHeadOutput(cut[0][0], cut[1][0], cut[2][0], cut[0][1], cut[1][1], cut[2][1], dn)

    # ----- losses ------------------------------------------------------------------------------------
    def _layer_losses(self, logits: torch.Tensor, codes: torch.Tensor, iou: torch.Tensor | None,
                      labels: torch.Tensor, boxes: torch.Tensor, positive: torch.Tensor, cls_norm: float,
                      reg_norm: float) -> dict[str, torch.Tensor]:
        """Weighted losses of N predictions (logits [N, 10], codes [N, 10], iou [N]) against class labels [N]
        (10 = background) and boxes [N, 9] (read where ``positive`` [N] or regressed, see callers)."""
        out = {"cls": self.loss_weights["cls"] * sigmoid_focal_loss(logits.float(), labels, self.focal_alpha,
                                                                    self.focal_gamma) / max(cls_norm, 1.0)}
        w = codes.new_tensor(self.code_weights)
        if positive.any():
            target = self.coder.encode(boxes[positive])
            l1 = ((codes[positive] - target).abs() * w).sum()
        else:
            l1 = codes.sum() * 0.0
        out["bbox"] = self.loss_weights["bbox"] * l1 / max(reg_norm, 1.0)
        if iou is not None:
            if positive.any():
                with torch.no_grad():
                    overlap = paired_iou_3d(self.coder.decode(codes[positive].detach().float()), boxes[positive].float())
                has = overlap > 0  # the official loss skips pairs that do not overlap at all
                err = (iou[positive] - (overlap * 2 - 1)).abs()
                ious = (err * has).sum() / max(int(has.sum()), 1)
            else:
                ious = iou.sum() * 0.0
            out["iou"] = self.loss_weights["iou"] * ious
        return out

    def loss(self, out: QueryHeadOutput, boxes: Sequence[torch.Tensor], labels: Sequence[torch.Tensor]
             ) -> dict[str, torch.Tensor]:
        """Weighted {"cls", "bbox", "iou"} (+ "dn_*" with denoising) summed over the decoder layers, against
        boxes [M_b, 9] / labels [M_b] per frame (boxes centred outside ``pc_range`` are left out)."""
        Lyr, B, Q, _ = out.logits.shape
        if len(boxes) != B or len(labels) != B:
            raise ValueError(f"head.loss: {len(boxes)} box lists for a batch of {B}")
        boxes, labels = self.in_range(boxes, labels)
        total_pos = max(sum(int(b.shape[0]) for b in boxes), 1)
        terms: dict[str, torch.Tensor] = {}

        def add(prefix: str, parts: dict[str, torch.Tensor]) -> None:
            for k, v in parts.items():
                terms[prefix + k] = terms.get(prefix + k, 0.0) + v

        gt_codes = [self.coder.encode(b[:, :9].float()) for b in boxes]
        for layer in range(Lyr):
            cls_t = torch.full((B, Q), NUM_CLASSES, dtype=torch.long, device=out.logits.device)
            box_t = out.codes.new_zeros(B, Q, 9)
            pos = torch.zeros(B, Q, dtype=torch.bool, device=out.logits.device)
            for b in range(B):
                qi, gi = self.assigner(out.logits[layer, b].detach(), out.codes[layer, b].detach(), gt_codes[b],
                                       labels[b].long())
                cls_t[b, qi] = labels[b].long()[gi]
                box_t[b, qi] = boxes[b][gi, :9].to(box_t.dtype)
                pos[b, qi] = True
            add("", self._layer_losses(out.logits[layer].flatten(0, 1), out.codes[layer].flatten(0, 1),
                                       None if out.iou is None else out.iou[layer].flatten(), cls_t.flatten(),
                                       box_t.flatten(0, 1), pos.flatten(), total_pos, total_pos))
            if out.dn is not None:
                dn = out.dn
                n = dn.batch.numel()
                parts = self._layer_losses(
                    out.dn_logits[layer][dn.batch, dn.slot], out.dn_codes[layer][dn.batch, dn.slot],
                    None if out.dn_iou is None else out.dn_iou[layer][dn.batch, dn.slot], dn.labels, dn.boxes,
                    torch.ones(n, dtype=torch.bool, device=dn.labels.device),
                    n * math.pi / 6 * self.dn_split ** 3, n)  # official: expected share of positive copies
                add("dn_", {k: self.dn_weight * v for k, v in parts.items()})
        return terms

    # ----- inference ---------------------------------------------------------------------------------
    @torch.no_grad()
    def decode(self, out: QueryHeadOutput) -> list[Detections]:
        """Last layer -> top ``max_boxes`` (query, class) pairs per frame, no NMS; one ``Detections`` per frame."""
        prob = out.logits[-1].float().sigmoid()  # [B, Q, 10]
        B, Q, C = prob.shape
        K = min(self.max_boxes, Q * C)
        cls_score, idx = prob.flatten(1).topk(K, dim=1)
        query, label = torch.div(idx, C, rounding_mode="floor"), idx % C
        b = torch.arange(B, device=prob.device)[:, None]
        boxes = self.coder.decode(out.codes[-1].float()[b, query])
        score = cls_score
        if self.iou_score_power > 0 and out.iou is not None:
            iou = ((out.iou[-1].float()[b, query] + 1) * 0.5).clamp(0, 1)
            score = cls_score.pow(1 - self.iou_score_power) * iou.pow(self.iou_score_power)
        keep = score > self.score_threshold
        if self.post_center_range is not None:
            keep &= centres_inside(boxes, self.post_center_range)
        results = []
        for i in range(B):
            sc = score[i][keep[i]]
            order = sc.argsort(descending=True)
            results.append(Detections(boxes[i][keep[i]][order], sc[order], label[i][keep[i]][order]))
        return results
