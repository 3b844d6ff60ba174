"""BEVFormer-style view transform: voxel queries attend to multi-camera FPN features.

Each voxel of the unified grid owns one learnable query. Its reference point is the
voxel centre itself (the volume is already 3D, so BEVFormer's pillar of heights per
BEV cell is not needed); it is projected into every camera with ``lidar2img``. Spatial
cross-attention (SCA) is multi-scale deformable attention written in plain torch:
sampling offsets and attention weights are predicted from the query by Linear
layers, values are read with ``F.grid_sample`` at reference + offset on every FPN
level, and the result is averaged over the cameras that see the reference point
(camera depth > ``depth_eps`` and the projected pixel inside the image).

Voxels seen by no camera get exactly zero image contribution (the SCA output is
masked after its output projection), so their features come from the query path only
(their learned query through the residual/FFN/LayerNorm stack). The positional
embedding of the voxel centre is added to the query only where offsets and attention
weights are predicted, as in BEVFormer; the per-voxel learned query already makes
every voxel's query path distinct.

Like BEVFormer's "query rebatch", each camera only processes the voxels it sees: the
visible voxels of every (frame, camera) pair are packed into a padded slot list, so
the sampling cost scales with the number of visible (voxel, camera) pairs rather than
with V x N.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from unipad.geometry import VolumeGrid, project_points
from unipad.view_transforms.common import ViewTransformOutput, check_inputs, conv3d_stack


class SpatialCrossAttention(nn.Module):
    """Multi-camera, multi-scale deformable attention for voxel queries (pure torch).

    Offsets are expressed in feature cells of each level (BEVFormer's convention:
    normalised location = reference + offset / (w_l, h_l)).

    Args:
        embed_dims: query / value width D; must be divisible by ``num_heads``.
        num_heads: attention heads.
        num_levels: FPN levels L that are sampled.
        num_points: sampling points P per head and level.
        value_dims: channels of the image features (default ``embed_dims``).
        chunk_size: visible slots per camera processed at once (None = all); when
            gradients are enabled each chunk is recomputed in backward (activation
            checkpointing), so peak memory scales with the chunk.
    """

    def __init__(
        self,
        embed_dims: int,
        num_heads: int,
        num_levels: int,
        num_points: int,
        value_dims: int | None = None,
        chunk_size: int | None = None,
    ):
        super().__init__()
        if embed_dims % num_heads != 0:
            raise ValueError(f"embed_dims={embed_dims}: expected a multiple of num_heads={num_heads}")
        self.embed_dims = embed_dims
        self.num_heads = num_heads
        self.num_levels = num_levels
        self.num_points = num_points
        self.chunk_size = chunk_size
        self.value_proj = nn.Linear(value_dims or embed_dims, embed_dims)
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * num_levels * num_points * 2)
        self.attention_weights = nn.Linear(embed_dims, num_heads * num_levels * num_points)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Deformable-DETR initialisation: offsets start on a ring of growing radius per head."""
        nn.init.zeros_(self.sampling_offsets.weight)
        angles = torch.arange(self.num_heads, dtype=torch.float32) * (2.0 * math.pi / self.num_heads)
        ring = torch.stack([angles.cos(), angles.sin()], -1)
        ring = ring / ring.abs().amax(-1, keepdim=True)
        ring = ring[:, None, None, :].repeat(1, self.num_levels, self.num_points, 1)
        ring = ring * torch.arange(1, self.num_points + 1, dtype=torch.float32)[None, None, :, None]
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(ring.reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def project_values(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Value projection of each level: [B, N, C, h_l, w_l] -> [B, N, D, h_l, w_l] (1x1, shared over levels)."""
        out = []
        for f in features:
            v = torch.einsum("bnchw,oc->bnohw", f, self.value_proj.weight)
            out.append(v + self.value_proj.bias[None, None, :, None, None])
        return out

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        values: list[torch.Tensor],
        ref_points: torch.Tensor,
        visible: torch.Tensor,
    ) -> torch.Tensor:
        """Image contribution of every voxel.

        Args:
            query: [B, V, D] voxel queries.
            query_pos: [V, D] or [B, V, D] positional embedding, added to the query before
                predicting offsets and weights.
            values: L tensors [B, N, D, h_l, w_l], already value-projected (``project_values``).
            ref_points: [B, N, V, 2] reference pixel (u / W, v / H) in [0, 1] per camera
                (0 = left/top image edge; pixel centres at (c + 0.5) / W).
            visible: [B, N, V] bool, the reference point is seen by the camera.

        Returns:
            [B, V, D]: output projection of the camera-averaged sample; exactly zero where
            no camera sees the voxel.
        """
        B, V, D = query.shape
        N = visible.shape[1]
        Hh, L, P = self.num_heads, self.num_levels, self.num_points
        if len(values) != L:
            raise ValueError(f"values: expected {L} levels, got {len(values)}")
        q = query + query_pos
        offsets = self.sampling_offsets(q).view(B, V, Hh, L, P, 2)
        weights = self.attention_weights(q).view(B, V, Hh, L * P).softmax(-1).view(B, V, Hh, L, P)

        # Rebatch: the visible voxels of each (frame, camera) come first, padded to the max count.
        per_cam = visible.sum(-1)  # [B, N]
        n_slots = int(per_cam.max()) if per_cam.numel() else 0
        count = visible.sum(1)  # [B, V] cameras seeing each voxel
        if n_slots == 0:
            # nothing visible: zero contribution, but keep every parameter in the graph (DDP)
            touch = offsets.sum() + weights.sum() + sum(v.sum() for v in values)
            return self.output_proj(query.new_zeros(B, V, D)) * 0.0 + 0.0 * touch
        order = torch.argsort((~visible).to(torch.int8), dim=-1, stable=True)[..., :n_slots]  # [B, N, S]
        slot_valid = torch.arange(n_slots, device=query.device) < per_cam[..., None]  # [B, N, S]
        b_idx = torch.arange(B, device=query.device)[:, None, None]
        off_s = offsets[b_idx, order]  # [B, N, S, Hh, L, P, 2]
        w_s = weights[b_idx, order]  # [B, N, S, Hh, L, P]
        ref_s = torch.gather(ref_points, 2, order[..., None].expand(B, N, n_slots, 2))  # [B, N, S, 2]

        if self.chunk_size is None or self.chunk_size >= n_slots:
            sampled = self._sample(values, ref_s, off_s, w_s)
        else:
            parts = []
            for s0 in range(0, n_slots, self.chunk_size):
                sl = slice(s0, s0 + self.chunk_size)
                args = (ref_s[:, :, sl], off_s[:, :, sl], w_s[:, :, sl])
                if torch.is_grad_enabled():
                    parts.append(checkpoint(self._sample, values, *args, use_reentrant=False))
                else:
                    parts.append(self._sample(values, *args))
            sampled = torch.cat(parts, dim=2)
        sampled = sampled * slot_valid[..., None].to(sampled.dtype)  # [B, N, S, D]

        # Scatter the slots back to their voxels and average over the cameras that see them.
        flat = (torch.arange(B, device=query.device)[:, None, None] * V + order).reshape(-1)
        total = sampled.new_zeros(B * V, D).index_add(0, flat, sampled.reshape(-1, D)).view(B, V, D)
        mean = total / count.clamp_min(1)[..., None].to(total.dtype)
        return self.output_proj(mean) * (count > 0)[..., None].to(total.dtype)

    def _sample(
        self, values: list[torch.Tensor], ref: torch.Tensor, off: torch.Tensor, w: torch.Tensor
    ) -> torch.Tensor:
        """Weighted deformable samples: ref [B, N, S, 2], off [B, N, S, Hh, L, P, 2], w [B, N, S, Hh, L, P] -> [B, N, S, D]."""
        B, N, S = ref.shape[:3]
        Hh, P = self.num_heads, self.num_points
        dh = self.embed_dims // Hh
        acc = None
        for lvl, value in enumerate(values):
            h, wd = value.shape[-2:]
            scale = ref.new_tensor([wd, h])
            loc = ref[:, :, :, None, None, :] + off[:, :, :, :, lvl] / scale  # [B, N, S, Hh, P, 2] in [0, 1]
            grid = (2.0 * loc - 1.0).permute(0, 1, 3, 2, 4, 5).reshape(B * N * Hh, S, P, 2)
            v = value.reshape(B * N * Hh, dh, h, wd)
            samp = F.grid_sample(v, grid.to(v.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)  # [BNH, dh, S, P]
            wl = w[:, :, :, :, lvl].permute(0, 1, 3, 2, 4).reshape(B * N * Hh, S, P)
            term = torch.einsum("kcsp,ksp->kcs", samp, wl)
            acc = term if acc is None else acc + term
        return acc.view(B, N, Hh, dh, S).permute(0, 1, 4, 2, 3).reshape(B, N, S, Hh * dh)


class _EncoderLayer(nn.Module):
    """One layer: q = LN(q + SCA(q)); q = LN(q + FFN(q))."""

    def __init__(self, embed_dims: int, num_heads: int, num_levels: int, num_points: int, value_dims: int,
                 ffn_dims: int, dropout: float, chunk_size: int | None):
        super().__init__()
        self.cross_attn = SpatialCrossAttention(embed_dims, num_heads, num_levels, num_points, value_dims, chunk_size)
        self.norm1 = nn.LayerNorm(embed_dims)
        self.ffn = nn.Sequential(
            nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn_dims, embed_dims)
        )
        self.norm2 = nn.LayerNorm(embed_dims)
        self.drop = nn.Dropout(dropout)

    def forward(self, query, query_pos, features, ref_points, visible):
        values = self.cross_attn.project_values(features)
        query = self.norm1(query + self.drop(self.cross_attn(query, query_pos, values, ref_points, visible)))
        return self.norm2(query + self.drop(self.ffn(query)))


class BEVFormerViewTransform(nn.Module):
    """Voxel queries + spatial cross-attention -> unified volume [B, C_out, Z, Y, X].

    Args:
        grid: the unified voxel grid (LiDAR frame, metres); one query per voxel.
        in_channels: channels C of every FPN level.
        embed_dims: query width D (multiple of ``num_heads``).
        num_heads: attention heads.
        num_points: sampling points per head and level.
        num_levels: number of FPN levels passed to ``forward``.
        num_layers: encoder layers (SCA + FFN each, post-norm).
        out_channels: output channels (default ``embed_dims``); a final Linear maps D -> C_out.
        ffn_dims: FFN hidden width (default 2 * embed_dims).
        dropout: dropout after attention/FFN (BEVFormer uses 0.1; default 0).
        depth_eps: minimum camera depth in metres for a reference point to count as visible.
        chunk_size: visible voxel slots per camera sampled at once, with activation
            checkpointing under autograd (None = all at once).
        num_convs: Conv3d k3 + BN + ReLU layers applied to the volume (0 in pre-training; the
            camera fine-tune sets 3 for every view transform, as the official recipe).
    """

    # keys a pre-training hand-off may lack: the volume convs are new at fine-tuning (pre-training has none)
    handoff_optional_prefixes: tuple[str, ...] = ("convs.",)

    def __init__(
        self,
        grid: VolumeGrid,
        in_channels: int,
        embed_dims: int = 64,
        num_heads: int = 4,
        num_points: int = 4,
        num_levels: int = 1,
        num_layers: int = 1,
        out_channels: int | None = None,
        ffn_dims: int | None = None,
        dropout: float = 0.0,
        depth_eps: float = 1e-5,
        chunk_size: int | None = None,
        num_convs: int = 0,
    ):
        super().__init__()
        for name, val in (("in_channels", in_channels), ("embed_dims", embed_dims), ("num_heads", num_heads),
                          ("num_points", num_points), ("num_levels", num_levels), ("num_layers", num_layers)):
            if int(val) < 1:
                raise ValueError(f"view_transform.{name}={val}: expected a positive integer")
        if out_channels is not None and out_channels < 1:
            raise ValueError(f"view_transform.out_channels={out_channels}: expected a positive integer or None")
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"view_transform.chunk_size={chunk_size}: expected a positive integer or None")
        if embed_dims % num_heads != 0:
            raise ValueError(f"view_transform.embed_dims={embed_dims}: expected a multiple of num_heads={num_heads}")
        self.grid = grid
        self.in_channels = in_channels
        self.embed_dims = embed_dims
        self.num_levels = num_levels
        self.out_channels = out_channels if out_channels is not None else embed_dims
        self.depth_eps = depth_eps
        Z, Y, X = grid.shape_zyx
        num_voxels = Z * Y * X
        centres = grid.voxel_centres().reshape(num_voxels, 3)  # [V, 3] metres, (z, y, x)-major order
        self.register_buffer("centres", centres, persistent=False)
        lower, upper = grid.lower, grid.upper
        self.register_buffer("centres_unit", (centres - lower) / (upper - lower), persistent=False)  # [V, 3] in (0, 1)

        self.query = nn.Parameter(torch.empty(num_voxels, embed_dims))
        nn.init.normal_(self.query, std=0.02)
        self.pos_mlp = nn.Sequential(nn.Linear(3, embed_dims), nn.ReLU(inplace=True), nn.Linear(embed_dims, embed_dims))
        self.layers = nn.ModuleList(
            _EncoderLayer(embed_dims, num_heads, num_levels, num_points, in_channels, ffn_dims or 2 * embed_dims, dropout,
                          chunk_size)
            for _ in range(num_layers)
        )
        self.out_proj = nn.Linear(embed_dims, self.out_channels)
        self.convs = conv3d_stack(self.out_channels, num_convs)

    def reference_points(self, lidar2img: torch.Tensor, image_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Project the voxel centres into every camera.

        Args:
            lidar2img: [B, N, 4, 4] LiDAR frame -> homogeneous pixel (u*z, v*z, z, 1).
            image_hw: (H, W) image size in pixels.

        Returns:
            ref [B, N, V, 2]: (u / W, v / H), 0 at the image's top-left corner.
            visible [B, N, V] bool: camera depth > depth_eps and 0 <= u < W, 0 <= v < H.
        """
        H, W = image_hw
        centres = self.centres.to(lidar2img.dtype)
        uv, z = project_points(centres.expand(*lidar2img.shape[:2], *centres.shape), lidar2img)
        visible = (z > self.depth_eps) & (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
        ref = uv / uv.new_tensor([W, H])
        return ref, visible

    def _check(self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]) -> None:
        check_inputs(features, lidar2img, image_hw)
        if len(features) != self.num_levels:
            raise ValueError(f"features: expected num_levels={self.num_levels} FPN levels, got {len(features)}")
        for i, f in enumerate(features):
            if f.shape[2] != self.in_channels:
                raise ValueError(f"features[{i}]: expected {self.in_channels} channels, got {f.shape[2]}")

    def forward(self, features: list[torch.Tensor], lidar2img: torch.Tensor, image_hw: tuple[int, int]) -> ViewTransformOutput:
        """Lift multi-camera FPN features into the unified voxel volume.

        Args:
            features: ``num_levels`` FPN levels, each [B, N, C_in, h_l, w_l], covering the
                whole image (one feature cell = (H / h_l) x (W / w_l) pixels).
            lidar2img: [B, N, 4, 4] LiDAR frame -> homogeneous pixel (u*z, v*z, z, 1);
                pixel (r, c) covers [c, c+1) x [r, r+1).
            image_hw: (H, W) size in pixels of the images the features came from.

        Returns:
            ViewTransformOutput with volume [B, C_out, Z, Y, X]; depth_logits and depth_bins None.
        """
        self._check(features, lidar2img, image_hw)
        B = lidar2img.shape[0]
        dtype = features[0].dtype
        # project in at least float32 even when the features are half precision
        geo_dtype = torch.promote_types(torch.promote_types(lidar2img.dtype, dtype), torch.float32)
        ref, visible = self.reference_points(lidar2img.to(geo_dtype), image_hw)
        query = self.query.to(dtype)[None].expand(B, -1, -1)
        query_pos = self.pos_mlp(self.centres_unit.to(dtype))
        for layer in self.layers:
            query = layer(query, query_pos, features, ref, visible)
        out = self.out_proj(query)  # [B, V, C_out]
        Z, Y, X = self.grid.shape_zyx
        volume = self.convs(out.transpose(1, 2).reshape(B, self.out_channels, Z, Y, X))
        return ViewTransformOutput(volume=volume, depth_logits=None, depth_bins=None)
