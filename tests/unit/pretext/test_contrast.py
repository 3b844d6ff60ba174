"""pretext=contrast (PPKT): the pairs, the pixel sampling and InfoNCE on known answers; the 2D network frozen and
never random; two steps of the preset=test model through the config train the LiDAR encoder."""
import copy
import math

import pytest
import torch
from hydra.utils import instantiate

from tests.conftest import compose_config
from tests.unit.rays.scene import make_batch
from unipad.artifacts.export import export_pretrained
from unipad.encoders.camera_convnext import ConvNeXt
from unipad.geometry import VolumeGrid, project_points
from unipad.pretext.base import PretextInput
from unipad.pretext.contrast import PixelPointContrast, info_nce, point_pixel_pairs
from unipad.types import BranchOutput, VoxelVolume

pytestmark = pytest.mark.usefixtures("one_thread")
GRID = VolumeGrid([-16, -16, -3, 16, 16, 3], [2, 2, 1.5])  # the preset=test grid
NANO = {"depths": [1, 1, 2, 1], "dims": [16, 32, 64, 128]}  # conf/pretext/contrast.yaml's image_net


class CoordinateNet(torch.nn.Module):
    """A stand-in 2D network: one stride-8 map whose channels are the map's own (column, row) indices."""

    init, out_channels = "stage", [2]

    def forward(self, x):
        h, w = x.shape[-2] // 8, x.shape[-1] // 8
        rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        return [torch.stack([cols, rows]).float().expand(x.shape[0], 2, h, w)]


def test_info_nce_known_answer():
    a = torch.eye(4)
    loss, hits = info_nce(a, a.clone(), temperature=0.5)
    # each row: logit 2 for its pair, 0 for the 3 others
    assert loss.item() == pytest.approx(-math.log(math.exp(2) / (math.exp(2) + 3)), rel=1e-6)
    assert hits.item() == 4
    _, hits = info_nce(a, a.flip(0), temperature=0.5)
    assert hits.item() == 0


def test_pairs_are_points_inside_a_camera_image_at_their_projection():
    batch = make_batch()  # a wall 10 m ahead seen by camera 0 only, one point too close, nothing behind camera 1
    xyz, cam, uv, valid = point_pixel_pairs(batch.points, batch.points_batch, batch.lidar2img, batch.image_hw, 400,
                                            torch.Generator().manual_seed(0))
    n_front = int(((batch.points[:, 0] == 10.0)).sum())
    assert int(valid.sum()) == n_front + 1 and (cam[valid] == 0).all()  # the close point projects too (no range cut)
    want, _ = project_points(xyz[valid][None], batch.lidar2img[0, 0])
    assert torch.allclose(uv[valid], want[0], atol=1e-5)


def test_pixel_features_are_sampled_at_the_pixel():
    net = PixelPointContrast(8, CoordinateNet(), image_level=0, pad_divisor=8)
    images = torch.zeros(1, 2, 3, 32, 48)
    uv = torch.tensor([[[4.0, 4.0], [20.0, 12.0], [44.0, 28.0]]])  # stride-8 cell centres (0,0), (2,1), (5,3)
    got = net.pixel_features(images, torch.tensor([[0, 1, 1]]), uv)
    assert torch.allclose(got, torch.tensor([[[0.0, 0.0], [2.0, 1.0], [5.0, 3.0]]]), atol=1e-5)


def test_a_random_2d_network_is_refused_and_a_loaded_one_stays_frozen():
    with pytest.raises(ValueError, match=r"pretext.image_net.init=random: PPKT transfers a pre-trained 2D"):
        PixelPointContrast(8, ConvNeXt(**NANO))
    pretext = PixelPointContrast(8, CoordinateNet(), image_level=0).train()
    assert not pretext.image_net.training and not any(p.requires_grad for p in pretext.image_net.parameters())


def test_the_loss_trains_the_volume_not_the_image_features():
    batch = make_batch()
    vol = VoxelVolume(torch.randn(1, 8, *GRID.shape_zyx, generator=torch.Generator().manual_seed(0)), GRID)
    vol.features.requires_grad_(True)
    pretext = PixelPointContrast(8, CoordinateNet(), image_level=0, pairs_per_frame=64)
    res = pretext(PretextInput(vol, batch, [BranchOutput(vol, None)]), torch.Generator().manual_seed(1))
    assert torch.isfinite(res.terms["contrast"])
    res.terms["contrast"].backward()
    assert vol.features.grad.abs().sum() > 0
    top1 = pretext.metrics(res.sums)["contrast_top1"]
    assert 0 <= top1 <= 1


def test_two_steps_through_the_config_train_the_lidar_encoder(tmp_path):
    torch.manual_seed(0)
    stage = export_pretrained(tmp_path / "stage.pt", {"camera_encoder": ConvNeXt(**NANO)}, None)  # a 2D stage's export
    cfg = compose_config(["preset=test", "pretext=contrast", f"task.pretext.image_net.weights={stage}"], run_dir=tmp_path)
    assert cfg.data.load_images and cfg.mask is None and cfg.optimized_metric == "val/loss_contrast"
    task = instantiate(cfg.task, run_config=None)
    batch = make_batch()
    parts = task.export_modules()
    before = copy.deepcopy(parts["lidar_encoder"].state_dict())
    frozen = copy.deepcopy(task.pretext.image_net.state_dict())
    opt = torch.optim.Adam([p for p in task.parameters() if p.requires_grad], lr=1e-3)
    for step in range(2):
        total, terms, _ = task.shared_step(batch, "train", step)
        assert torch.isfinite(total) and set(terms) == {"contrast"}
        opt.zero_grad()
        total.backward()
        opt.step()
    after = parts["lidar_encoder"].state_dict()
    assert any(not torch.equal(v, after[k]) for k, v in before.items())
    assert all(torch.equal(v, task.pretext.image_net.state_dict()[k]) for k, v in frozen.items())
