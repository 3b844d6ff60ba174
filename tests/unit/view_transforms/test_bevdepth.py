import math

import torch

from unipad.geometry import make_lidar2img
from unipad.view_transforms.bevdepth import (
    BEVDepthViewTransform,
    camera_parameters,
    decompose_lidar2img,
)

from .rig import H, W, rig, tiny_grid

BINS = [1.0, 6.0, 0.5]  # 1.0, 1.5, ..., 5.5 m (D = 10)
D = 10


def _rotation(yaw: float, pitch: float) -> torch.Tensor:
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = torch.tensor([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    ry = torch.tensor([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]], dtype=torch.float64)
    return rz @ ry


def test_decompose_lidar2img_recovers_intrinsics_and_pose():
    _, k, c2l = rig([(-3.0, True), (3.0, False)])
    c2l = c2l.clone()
    c2l[0, 1, :3, :3] = _rotation(0.7, -0.2) @ c2l[0, 1, :3, :3]
    c2l[0, 1, :3, 3] = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    k = k.clone()
    k[0, 1] = torch.tensor([[500.0, 0.0, 320.0], [0.0, 480.0, 200.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    k_hat, c2l_hat = decompose_lidar2img(make_lidar2img(k, c2l))
    assert torch.allclose(k_hat, k, atol=1e-9)
    assert torch.allclose(c2l_hat, c2l, atol=1e-9)
    params = camera_parameters(make_lidar2img(k, c2l), (H, W))
    assert params.shape == (1, 2, 16)
    assert torch.allclose(params[0, 0, :4], torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=torch.float64))
    assert torch.allclose(params[0, 1, -3:], torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64))


def test_forward_is_camera_aware_and_gradients_reach_every_part():
    l2i, k, c2l = rig([(-3.0, True), (3.0, False)], batch=2)
    vt = BEVDepthViewTransform(tiny_grid(), 4, 3, depth_bins=BINS, level=0, mlp_hidden=8).double()
    feat = torch.randn(2, 2, 4, H // 2, W // 2, dtype=torch.float64, requires_grad=True)
    out = vt([feat], l2i, (H, W))
    assert out.volume.shape == (2, 3, 2, 4, 4)
    assert out.depth_logits.shape == (2, 2, D, H // 2, W // 2)
    gt = torch.rand(2, 2, H, W, dtype=torch.float64) * 5 + 1.0
    loss = out.volume.square().sum() + vt.depth_loss(out.depth_logits, out.depth_bins, gt)
    loss.backward()
    assert feat.grad.abs().sum() > 0
    for name, p in vt.depth_net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    # another focal length with the same features changes the depth logits
    vt.eval()
    k2 = k.clone()
    k2[..., 0, 0] = k2[..., 1, 1] = 8.0
    a = vt([feat], l2i, (H, W)).depth_logits
    b = vt([feat], make_lidar2img(k2, c2l), (H, W)).depth_logits
    assert not torch.allclose(a, b)
