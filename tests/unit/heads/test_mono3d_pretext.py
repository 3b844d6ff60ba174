"""The FCOS3D-style pretext (pretext2d=mono3d): projection into a camera, center-sampling assignment and loss terms
against hand-computed values on tiny cases."""
import math

import pytest
import torch

from unipad.encoders.camera_convnext import ConvNeXt
from unipad.heads.mono3d_pretext import Mono3DPretext, Mono3DTargets, assign_targets, camera_objects, mono3d_losses

pytestmark = pytest.mark.usefixtures("one_thread")
K = torch.tensor([[100.0, 0.0, 48.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]])
HW = (64, 96)


def front_camera() -> tuple[torch.Tensor, torch.Tensor]:
    """(lidar2img, cam2lidar) of an OpenCV camera at (1, 0, 1.5) looking along LiDAR +x (cam x = -y, y = -z)."""
    cam2lidar = torch.eye(4)
    cam2lidar[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: cam axes
    cam2lidar[:3, 3] = torch.tensor([1.0, 0.0, 1.5])
    k4 = torch.eye(4)
    k4[:3, :3] = K
    return k4 @ torch.linalg.inv(cam2lidar), cam2lidar


def box(x, y, z, yaw=0.0, lwh=(4.0, 2.0, 1.5)) -> list[float]:
    return [x, y, z, *lwh, yaw, 0.0, 0.0]


def test_camera_objects_projects_centre_depth_size_and_camera_yaw():
    l2i, c2l = front_camera()
    boxes = torch.tensor([box(11, 2, 2.5),                      # cam (-2, -1, 10): (u, v) = (28, 22)
                          box(6, 0, 1.5, math.pi / 2, (1, 1, 2)),  # cam (0, 0, 5): (48, 32), heading cam -x
                          box(-5, 0, 1.5),                      # behind the camera
                          box(3, 5, 1.5),                       # in front, projects left of the image (u = -202)
                          box(1.3, 0, 1.5)])                    # 0.3 m in front: under min_depth 0.5
    uv, codes, labels = camera_objects(boxes, torch.tensor([0, 5, 1, 2, 3]), l2i, c2l, HW)
    assert labels.tolist() == [0, 5]
    torch.testing.assert_close(uv, torch.tensor([[28.0, 22.0], [48.0, 32.0]]), atol=1e-4, rtol=0)
    # yaw 0 heads along cam +z: rotation_y = atan2(-1, 0) = -pi/2; yaw pi/2 heads along cam -x: rotation_y = pi
    want = torch.tensor([[math.log(10), math.log(4), math.log(2), math.log(1.5), -1.0, 0.0],
                         [math.log(5), 0.0, 0.0, math.log(2), 0.0, -1.0]])
    torch.testing.assert_close(codes, want, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"expected \[M, 9\]"):
        camera_objects(boxes[:, :7], torch.zeros(5, dtype=torch.long), l2i, c2l, HW)


def test_assignment_samples_a_1p5_stride_square_around_the_projected_centre():
    codes = torch.arange(6.0)[None]
    t = assign_targets([(torch.tensor([[28.0, 22.0]]), codes, torch.tensor([3]))], (8, 12), 8, num_classes=4)
    # locations at 4 + 8 k px; |u - x| < 12 for x in {20, 28, 36} (j = 2..4), |v - y| < 12 for y in {12, 20, 28}
    labels = t.labels.view(8, 12)
    pos = (labels < 4).nonzero().tolist()
    assert pos == [[i, j] for i in (1, 2, 3) for j in (2, 3, 4)] and (labels[labels < 4] == 3).all()
    c = t.codes.view(8, 12, 8)
    torch.testing.assert_close(c[1, 2], torch.tensor([1.0, 1.25, 0, 1, 2, 3, 4, 5]))  # (28-20, 22-12) / 8
    torch.testing.assert_close(c[2, 3, :2], torch.tensor([0.0, 0.25]))
    ctr = t.centerness.view(8, 12)
    assert ctr[2, 3].item() == pytest.approx(math.exp(-2.5 * 2 / (math.sqrt(2) * 12)))
    assert ctr[1, 2].item() == pytest.approx(math.exp(-2.5 * math.sqrt(8**2 + 10**2) / (math.sqrt(2) * 12)))
    assert (ctr[labels == 4] == 0).all() and (t.codes.view(8, 12, 8)[labels == 4] == 0).all()
    # exactly 1.5 strides away is outside (FCOS3D: strictly inside the sampling square): (24, 20) -> x 12 and 36 out
    t = assign_targets([(torch.tensor([[24.0, 20.0]]), codes, torch.tensor([0]))], (8, 12), 8, num_classes=4)
    assert (t.labels.view(8, 12) < 4).nonzero().tolist() == [[i, j] for i in (1, 2, 3) for j in (2, 3)]


def test_assignment_gives_a_shared_location_to_the_nearest_centre():
    centres = torch.tensor([[28.0, 22.0], [46.0, 22.0]])
    t = assign_targets([(centres, torch.zeros(2, 6), torch.tensor([0, 1]))], (8, 12), 8, num_classes=2)
    labels = t.labels.view(8, 12)
    assert labels[2, 4].item() == 0  # (36, 20): 8.2 px from the first centre, 10.2 px from the second
    assert labels[2, 5].item() == 1  # (44, 20): 16 px from the first in x (outside its square)
    assert (labels[:, 2:5] < 2).sum() == 9 and (labels == 1).sum() == 6  # the second: x in {36, 44, 52} minus (36, *)
    with pytest.raises(ValueError, match=r"box labels in \[0, 2\], expected 0..1"):
        assign_targets([(centres, torch.zeros(2, 6), torch.tensor([0, 2]))], (8, 12), 8, num_classes=2)


def _targets() -> Mono3DTargets:
    """3 locations: class 0 (centerness 0.5), background, class 1 (centerness 0.25)."""
    codes = torch.zeros(1, 3, 8)
    codes[0, 0] = torch.tensor([1.0, -1.0, 2.0, 0, 0, 0, 0.5, 0.5])
    codes[0, 2] = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, -1.0, 0.0])
    return Mono3DTargets(torch.tensor([[0, 2, 1]]), codes, torch.tensor([[0.5, 0.0, 0.25]]))


def test_loss_terms_known_values():
    cls = torch.zeros(1, 2, 1, 3)
    cls[0, 0, 0, 0] = math.log(3)  # p = 0.75 for the first positive
    reg = torch.zeros(1, 9, 1, 3)
    reg[0, 0, 0, 0] = math.log(3)  # centerness p = 0.75 at the first positive
    reg[0, 1:3, 0, 0] = torch.tensor([0.5, -0.5])
    out = mono3d_losses(cls, reg, _targets(), code_weights=[1, 1, 0.2, 1, 1, 1, 1, 1])
    ln2 = math.log(2)
    # focal -alpha_t (1 - p_t)^2 log p_t: one positive at p 0.75, one at 0.5, 4 negatives at p 0.5; / (2 + 1)
    focal = 0.25 * 0.25**2 * -math.log(0.75) + 0.25 * 0.25 * ln2 + 4 * 0.75 * 0.25 * ln2
    assert out["cls"].item() == pytest.approx(focal / 3)
    bce = (-(0.5 * math.log(0.75) + 0.5 * math.log(0.25)) + ln2) / 2  # centerness targets 0.5, 0.25
    assert out["centerness"].item() == pytest.approx(bce)
    assert out["offset"].item() == pytest.approx((0.5 + 0.5) / 2)
    assert out["log_depth"].item() == pytest.approx(0.2 * 2 / 2)
    assert out["log_size"].item() == pytest.approx(3 / 2)
    assert out["yaw"].item() == pytest.approx((0.5 + 0.5 + 1) / 2)


def test_loss_without_a_positive_keeps_the_graph():
    cls = torch.zeros(2, 3, 1, 2, requires_grad=True)
    reg = torch.randn(2, 9, 1, 2, requires_grad=True)
    empty = Mono3DTargets(torch.full((2, 2), 3), torch.zeros(2, 2, 8), torch.zeros(2, 2))
    out = mono3d_losses(cls, reg, empty)
    assert out["cls"].item() == pytest.approx(12 * 0.75 * 0.25 * math.log(2) / 2)  # 12 negatives / (0 + 2 images)
    assert all(out[k].item() == 0 for k in ("centerness", "offset", "log_depth", "log_size", "yaw"))
    sum(out.values()).backward()
    assert reg.grad is not None and cls.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="code_weights: expected 8 values"):
        mono3d_losses(cls, reg, empty, code_weights=[1.0] * 9)


def test_head_runs_at_stride_8_and_learns_from_one_box():
    torch.manual_seed(0)
    dims = [8, 16, 32, 64]
    backbone = ConvNeXt(depths=[1, 1, 1, 1], dims=dims, out_indices=[0, 1, 2, 3])
    head = Mono3DPretext(dims, num_classes=10, width=32)
    l2i, c2l = front_camera()
    images = torch.randn(1, 3, *HW)
    boxes, labels = [torch.tensor([box(11, 2, 2.5)])], [torch.tensor([0])]
    out = head(backbone(images), images, boxes, labels, l2i[None], c2l[None])
    assert out["cls_logits"].shape == (1, 10, 8, 12) and out["reg"].shape == (1, 9, 8, 12)
    assert out["positives"].item() == 9  # the 3 x 3 square of the assignment test
    # the focal prior 0.01 at start: ~-log(0.99) * 0.75 * 0.01^2 per negative, the positives dominate
    assert out["loss_cls"].item() == pytest.approx(
        (9 * 0.25 * 0.99**2 * -math.log(0.01) + (960 - 9) * 0.75 * 0.01**2 * -math.log(0.99)) / 10, rel=0.05)
    out["loss"].backward()
    assert all(p.grad is not None for p in backbone.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="run it as experiment=pretrain2d_mono3d"):
        head(backbone(images), images, None, None)
    with pytest.raises(ValueError, match="unknown terms"):
        Mono3DPretext(dims, loss_weights={"depth": 1.0})
