"""Pixel-to-point contrast (PPKT: Liu et al., "Learning from 2D: Pixel-to-Point Knowledge Transfer", 2021).

A frozen 2D network that was pre-trained on images (here: an in-project 2D stage's ConvNeXt, or an ImageNet file)
teaches the LiDAR encoder: every LiDAR point that projects into a camera forms a pair (its 3D feature, the
image feature at its pixel), and an InfoNCE loss pulls each point's embedding towards its own pixel's and away
from the other pixels of the batch. PPKT reads the point network's per-point output; here the point feature is
the unified volume's trilinear feature at the point (the volume every fine-tune reads), through a two-layer MLP;
the pixel feature is bilinearly sampled from one level of the 2D network, through a linear layer (PPKT's
projection heads), both L2-normalised, temperature 0.07 (PPKT). Unmasked input, as PPKT. Only the LiDAR branch,
the projection and the two heads learn; the 2D network stays in eval mode with no gradient.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from unipad.encoders.camera_branch import prepare_images
from unipad.geometry import in_image, inside_box, project_points
from unipad.ops.trilinear import trilinear
from unipad.pretext.base import Pretext, PretextInput, PretextOutput
from unipad.rays.bundle import choose


def point_pixel_pairs(
    points: torch.Tensor,
    points_batch: torch.Tensor,
    lidar2img: torch.Tensor,
    image_hw: tuple[int, int],
    pairs_per_frame: int,
    generator: torch.Generator,
    grid=None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Up to ``pairs_per_frame`` (point, camera, pixel) pairs per frame, drawn among the points in front of a camera
    and inside its image (a point seen by two cameras may form two pairs).

    Args:
        points: [P, 3+F] packed LiDAR points (LiDAR frame, metres); points_batch: [P] frame index.
        lidar2img: [B, N, 4, 4] LiDAR -> pixel projections; image_hw: (H, W) of the images.
        grid: points outside its box are not used (None: no box).

    Returns:
        xyz [B, K, 3], camera index [B, K] long, pixel uv [B, K, 2] (x right, y down, pixels), valid [B, K] bool
        (K = pairs_per_frame; padding where valid is False).
    """
    B, N = lidar2img.shape[:2]
    K = int(pairs_per_frame)
    xyz_out = points.new_zeros(B, K, 3)
    cam_out = torch.zeros(B, K, dtype=torch.long, device=points.device)
    uv_out = points.new_zeros(B, K, 2)
    valid_out = torch.zeros(B, K, dtype=torch.bool, device=points.device)
    for b in range(B):
        pts = points[points_batch == b, :3]
        uv, z = project_points(pts[None].expand(N, -1, -1), lidar2img[b])  # [N, P_b, 2], [N, P_b]
        ok = in_image(uv, z, image_hw) & inside_box(grid, pts)[None]
        idx, valid = choose(ok.reshape(-1), K, generator)  # over (camera, point) pairs
        cam, pt = idx // pts.shape[0], idx % pts.shape[0]
        xyz_out[b], cam_out[b], valid_out[b] = pts[pt], cam, valid
        uv_out[b] = uv[cam, pt]
    return xyz_out, cam_out, uv_out, valid_out


def info_nce(a: torch.Tensor, b: torch.Tensor, temperature: float) -> tuple[torch.Tensor, torch.Tensor]:
    """InfoNCE of matched rows: a[i] with b[i] positive, every other b[j] negative.

    Args:
        a, b: [M, D] L2-normalised embeddings of M pairs.

    Returns:
        the mean loss, and the number of rows whose best match is their own pair (top-1 hits).
    """
    logits = a @ b.T / temperature
    target = torch.arange(len(a), device=a.device)
    return F.cross_entropy(logits, target), (logits.argmax(1) == target).sum()


class PixelPointContrast(Pretext):
    """PPKT-style pixel-to-point InfoNCE from a frozen pre-trained 2D network.

    Args:
        in_channels: the volume's channels (``neck.out_channels``).
        image_net: the 2D network (a ``ConvNeXt``; called on [BN, 3, H, W] ImageNet-normalised images, returns a
            list of maps); it must hold pre-trained weights (``init=stage`` or ``file``): a random one is refused.
        image_level: which of its outputs the pixel features come from.
        dim: embedding width.
        temperature: InfoNCE temperature (PPKT: 0.07).
        pairs_per_frame: (point, pixel) pairs drawn per frame (the negatives are the other pairs of the batch).
        image_mean, image_std: the normalisation of [0, 1] images (the camera branch's, ImageNet).
        pad_divisor: images are zero-padded bottom / right to a multiple of it (the backbone's deepest stride).
        loss_weights: ``contrast``.
    """

    def __init__(
        self,
        in_channels: int,
        image_net: nn.Module,
        image_level: int = 1,
        dim: int = 64,
        temperature: float = 0.07,
        pairs_per_frame: int = 1024,
        image_mean: tuple[float, ...] = (0.485, 0.456, 0.406),
        image_std: tuple[float, ...] = (0.229, 0.224, 0.225),
        pad_divisor: int = 32,
        loss_weights: dict[str, float] | None = None,
    ):
        super().__init__(loss_weights or {"contrast": 1.0}, ("contrast",))
        if getattr(image_net, "init", None) == "random":
            raise ValueError("pretext.image_net.init=random: PPKT transfers a pre-trained 2D network's features; "
                             "expected init=stage with weights= the export of experiment=pretrain2d_semantic (or "
                             "pretrain2d_spark), or init=file with an ImageNet ConvNeXt")
        levels = list(getattr(image_net, "out_channels", []))
        if not 0 <= int(image_level) < len(levels):
            raise ValueError(f"pretext.image_level={image_level}: expected an index into the 2D network's "
                             f"{len(levels)} output level(s)")
        if not temperature > 0:
            raise ValueError(f"pretext.temperature={temperature}: expected a positive temperature")
        if int(pairs_per_frame) < 2:
            raise ValueError(f"pretext.pairs_per_frame={pairs_per_frame}: expected at least 2 (one positive, "
                             f"one negative)")
        self.image_net = image_net.requires_grad_(False).eval()
        self.image_level, self.temperature = int(image_level), float(temperature)
        self.pairs_per_frame, self.pad_divisor = int(pairs_per_frame), int(pad_divisor)
        c, d = int(in_channels), int(dim)
        self.point_head = nn.Sequential(nn.Linear(c, d), nn.ReLU(), nn.Linear(d, d))
        self.pixel_head = nn.Linear(levels[self.image_level], d)
        self.register_buffer("mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True) -> PixelPointContrast:
        super().train(mode)
        self.image_net.eval()  # frozen: no drop path, fixed statistics
        return self

    @torch.no_grad()
    def pixel_features(self, images: torch.Tensor, cam: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """The 2D network's features at pixels.

        Args:
            images: [B, N, 3, H, W] in [0, 1]; cam: [B, K] camera index; uv: [B, K, 2] pixel coordinates.

        Returns:
            [B, K, C] bilinear samples of the chosen level (its map covers the padded image).
        """
        B, N = images.shape[:2]
        x = prepare_images(images.flatten(0, 1), self.mean, self.std, self.pad_divisor)
        Hp, Wp = x.shape[-2:]
        fmap = self.image_net(x)[self.image_level]  # [BN, C, h, w]
        norm = torch.stack([uv[..., 0] / Wp, uv[..., 1] / Hp], -1) * 2 - 1  # align_corners=False: map edge = pad edge
        # every camera map of a frame sampled at that frame's K pixels (B N C K values, small), then the pair's camera
        grid = norm[:, None].expand(B, N, -1, 2).reshape(B * N, 1, -1, 2)
        out = F.grid_sample(fmap, grid, mode="bilinear", align_corners=False)  # [BN, C, 1, K]
        out = out.view(B, N, out.shape[1], -1)
        index = cam[:, None, None, :].expand(B, 1, out.shape[2], cam.shape[1])
        return out.gather(1, index)[:, 0].transpose(1, 2)  # [B, K, C]

    def forward(self, inputs: PretextInput, generator: torch.Generator | None = None) -> PretextOutput:
        batch, volume = inputs.batch, inputs.volume
        if batch.images is None or batch.lidar2img is None:
            raise ValueError("pretext=contrast: the batch has no camera images; expected data with cameras and "
                             "data.load_images=true (conf/pretext/contrast.yaml sets it)")
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        xyz, cam, uv, valid = point_pixel_pairs(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw,
                                                self.pairs_per_frame, gen, volume.grid)
        if int(valid.sum()) < 2:
            raise ValueError("pretext=contrast: fewer than 2 LiDAR points project into the images of this batch; "
                             "expected LiDAR and cameras that overlap")
        point = trilinear(volume.features, volume.grid, xyz)[valid]  # [M, C]
        pixel = self.pixel_features(batch.images, cam, uv)[valid]  # [M, C2], no gradient
        a = F.normalize(self.point_head(point), dim=-1)
        b = F.normalize(self.pixel_head(pixel), dim=-1)
        loss, hits = info_nce(a, b, self.temperature)
        return PretextOutput({"contrast": loss}, {"contrast_top1": hits.float().detach(),
                                                  "contrast_pairs": valid.sum().float()})

    def metrics(self, sums: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``contrast_top1``: the fraction of pairs whose point embedding is nearest its own pixel's."""
        if "contrast_pairs" not in sums:
            return {}
        return {"contrast_top1": sums["contrast_top1"] / sums["contrast_pairs"].clamp_min(1)}
