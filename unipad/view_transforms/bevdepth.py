"""BEVDepth-style view transform: LSS with a camera-aware depth net.

The camera parameters of each view (normalised intrinsics and the camera-to-LiDAR pose,
recovered from lidar2img) go through an MLP whose output gates the depth and context
branches channel-wise (squeeze-excitation style: x * sigmoid(Linear(mlp(params)))), so the
depth prediction can depend on the camera it comes from. Its depth loss is
:func:`unipad.losses.depth.depth_loss`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.losses.depth import depth_loss
from unipad.view_transforms.lss import LSSViewTransform

CAMERA_PARAMS = 16  # fx/W, fy/H, cx/W, cy/H, cam2lidar rotation (9), camera centre (3, metres)


def decompose_lidar2img(lidar2img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split lidar2img [..., 4, 4] = K [R | t] into intrinsics K [..., 3, 3] and cam2lidar [..., 4, 4].

    Uses a QR factorisation of (K R)^-1 = R^T K^-1 with signs fixed so that K has a positive
    diagonal (an RQ decomposition); exact for pinhole cameras built by ``make_lidar2img``.
    """
    m = lidar2img[..., :3, :3]
    q, u = torch.linalg.qr(torch.linalg.inv(m))  # inv(m) = q u: q = R^T, u = K^-1 (up to signs)
    s = torch.sign(torch.diagonal(u, dim1=-2, dim2=-1))
    s = torch.where(s == 0, torch.ones_like(s), s)
    q = q * s[..., None, :]
    u = u * s[..., :, None]
    k = torch.linalg.inv(u)
    k = k / k[..., 2:3, 2:3]
    rot = q.transpose(-1, -2)  # lidar -> camera rotation R
    t = torch.linalg.solve(k, lidar2img[..., :3, 3:4])  # lidar -> camera translation
    cam2lidar = torch.zeros_like(lidar2img)
    cam2lidar[..., :3, :3] = rot.transpose(-1, -2)
    cam2lidar[..., :3, 3:4] = -rot.transpose(-1, -2) @ t
    cam2lidar[..., 3, 3] = 1.0
    return k, cam2lidar


def camera_parameters(lidar2img: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Camera descriptor [B, N, 16] for the camera-aware depth net (see ``CAMERA_PARAMS``)."""
    H, W = image_hw
    k, c2l = decompose_lidar2img(lidar2img)
    intr = torch.stack([k[..., 0, 0] / W, k[..., 1, 1] / H, k[..., 0, 2] / W, k[..., 1, 2] / H], dim=-1)
    return torch.cat([intr, c2l[..., :3, :3].flatten(-2), c2l[..., :3, 3]], dim=-1)


class _CameraAwareDepthNet(nn.Module):
    """Conv block -> (depth branch, context branch), each gated by an MLP of the camera parameters."""

    def __init__(self, in_channels: int, mid: int, depth_bins: int, context: int, mlp_hidden: int):
        super().__init__()
        self.reduce = nn.Sequential(
            nn.Conv2d(in_channels, mid, 3, padding=1, bias=False), nn.BatchNorm2d(mid), nn.ReLU(inplace=True)
        )
        self.cam_mlp = nn.Sequential(
            nn.Linear(CAMERA_PARAMS, mlp_hidden),
            nn.ReLU(inplace=True),
            nn.Linear(mlp_hidden, mlp_hidden),
            nn.ReLU(inplace=True),
        )
        self.depth_gate = nn.Linear(mlp_hidden, mid)
        self.context_gate = nn.Linear(mlp_hidden, mid)
        self.depth_head = nn.Sequential(
            nn.Conv2d(mid, mid, 3, padding=1, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, depth_bins, 1),
        )
        self.context_head = nn.Conv2d(mid, context, 1)

    def forward(self, x: torch.Tensor, cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [BN, C_in, h, w], cam [BN, 16] -> depth logits [BN, D, h, w], context [BN, C, h, w]."""
        x = self.reduce(x)
        emb = self.cam_mlp(cam)
        depth = self.depth_head(x * torch.sigmoid(self.depth_gate(emb))[:, :, None, None])
        context = self.context_head(x * torch.sigmoid(self.context_gate(emb))[:, :, None, None])
        return depth, context


class BEVDepthViewTransform(LSSViewTransform):
    """LSS lift-splat with a camera-aware depth net (BEVDepth).

    Args:
        grid: unified voxel grid.
        in_channels: channels of the chosen FPN level.
        out_channels: context channels C = output volume channels.
        depth_bins: [min, max, step] camera z-depth bins in metres.
        level: index of the FPN level that is lifted.
        mid_channels: width of the depth net (default: in_channels).
        mlp_hidden: width of the camera-parameter MLP.
        num_convs: Conv3d k3 + BN + ReLU layers applied to the volume (0 in pre-training).
    """

    def __init__(
        self,
        grid: VolumeGrid,
        in_channels: int,
        out_channels: int,
        depth_bins: Sequence[float] = (1.0, 60.0, 0.5),
        level: int = 0,
        mid_channels: int | None = None,
        mlp_hidden: int = 64,
        num_convs: int = 0,
    ):
        super().__init__(grid, in_channels, out_channels, depth_bins, level, mid_channels, num_convs)
        # replaces the plain LSS depth net built by the parent
        self.depth_net = _CameraAwareDepthNet(
            in_channels, self.mid_channels, self.bins.numel(), self.out_channels, int(mlp_hidden)
        )

    def predict(
        self, feature: torch.Tensor, lidar2img: torch.Tensor, image_hw: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth logits [B, N, D, h, w] and context [B, N, C, h, w], conditioned on each camera."""
        B, N, Ci, h, w = feature.shape
        cam = camera_parameters(lidar2img.to(feature.dtype), image_hw).reshape(B * N, -1)
        depth, context = self.depth_net(feature.reshape(B * N, Ci, h, w), cam)
        return depth.reshape(B, N, -1, h, w), context.reshape(B, N, -1, h, w)

    @staticmethod
    def depth_loss(depth_logits: torch.Tensor, depth_bins: torch.Tensor, gt_depth: torch.Tensor) -> torch.Tensor:
        """See :func:`unipad.losses.depth.depth_loss`."""
        return depth_loss(depth_logits, depth_bins, gt_depth)
