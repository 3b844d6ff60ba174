"""benchmarks/lift_coverage.py: which in-view voxels each view transform's own geometry reaches."""
import itertools
import json
import sys

import pytest
import torch
from omegaconf import OmegaConf

from tests.conftest import ROOT
from unipad.data.synthetic.world import SyntheticWorld
from unipad.geometry import VolumeGrid, make_lidar2img
from unipad.view_transforms.bevformer import BEVFormerViewTransform
from unipad.view_transforms.lss import LSSViewTransform
from unipad.view_transforms.uvtr import UVTRViewTransform

sys.path.insert(0, str(ROOT / "benchmarks"))
import lift_coverage as lc

pytestmark = pytest.mark.usefixtures("one_thread")

# 4 x 3 x 1 voxels of 1 m, centres x = 1..4, y = -1, 0, 1, z = 0 (LiDAR frame)
TINY_GRID = VolumeGrid([0.5, -1.5, -0.5, 4.5, 1.5, 0.5], [1.0, 1.0, 1.0])


def _one_camera() -> torch.Tensor:
    """[1, 4, 4] lidar2img of a camera at the origin looking along +x, f = 0.8 px, 2 x 2 px image.

    A centre (x, y, 0) lands at u = 1 - 0.8 y / x, v = 1: inside the image for every voxel of TINY_GRID."""
    K = torch.tensor([[[0.8, 0.0, 1.0], [0.0, 0.8, 1.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    cam2lidar = torch.eye(4, dtype=torch.float64)[None].clone()
    cam2lidar[0, :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # right, down, fwd
    return make_lidar2img(K, cam2lidar).float()


def _lss(grid: VolumeGrid, bins=(1.0, 4.0, 1.0)) -> LSSViewTransform:
    return LSSViewTransform(grid, in_channels=1, out_channels=1, depth_bins=bins)


def test_known_answer_one_camera_one_frustum_column():
    # bins 1, 2, 3 m: in view = the 3 x 3 voxels with x = 1..3 (x = 4 is beyond the last bin)
    # a 1 x 1 feature map: one column along the optical axis -> points (1, 0, 0), (2, 0, 0), (3, 0, 0): the y = 0 row
    out = lc.transform_coverage(_lss(TINY_GRID), _one_camera(), (2, 2), (2, 2), [(1, 1)])
    assert out["overall"] == {"fraction": pytest.approx(3 / 9), "in_view": 9, "covered": 3}
    assert out["bands"]["0-10"] == out["overall"]
    assert out["bands"]["10-20"] == {"fraction": None, "in_view": 0, "covered": 0}
    assert out["reached_outside_view"] == 0
    reached = lc.reached_mask(_lss(TINY_GRID), _one_camera(), (2, 2), [(1, 1)])
    expect = torch.zeros(1, 3, 4, dtype=torch.bool)
    expect[0, 1, :3] = True
    assert torch.equal(reached, expect)


def test_known_answer_two_columns_miss_the_middle_row():
    # a 1 x 2 map: columns at u = 0.5 and 1.5 -> y = +-0.625 x: voxels (x 1, 2) x (y -1, +1); x = 3 leaves the grid
    reached = lc.reached_mask(_lss(TINY_GRID), _one_camera(), (2, 2), [(1, 2)])
    expect = torch.zeros(1, 3, 4, dtype=torch.bool)
    expect[0, 0, :2] = expect[0, 2, :2] = True
    assert torch.equal(reached, expect)
    out = lc.transform_coverage(_lss(TINY_GRID), _one_camera(), (2, 2), (2, 2), [(1, 2)])
    assert (out["overall"]["in_view"], out["overall"]["covered"]) == (9, 4)


def test_voxel_sampling_transforms_reach_every_in_view_voxel():
    uvtr = UVTRViewTransform(TINY_GRID, in_channels=1, out_channels=1, levels=None, depth_bins=(1.0, 4.0, 1.0))
    out = lc.transform_coverage(uvtr, _one_camera(), (2, 2), (2, 2), [(1, 1), (2, 2)])
    assert out["overall"] == {"fraction": 1.0, "in_view": 9, "covered": 9}
    # BEVFormer has no depth bins: every centre ahead of the camera is in view, x = 4 included
    bevformer = BEVFormerViewTransform(TINY_GRID, in_channels=1, embed_dims=4, num_heads=1, num_points=1)
    out = lc.transform_coverage(bevformer, _one_camera(), (2, 2), (2, 2), [(1, 1)])
    assert out["overall"] == {"fraction": 1.0, "in_view": 12, "covered": 12}
    assert lc.depth_range(bevformer) == (1e-5, float("inf"))


def test_padding_is_not_in_view():
    # the image is 1 px high (v = 1 is outside it): nothing is in view, though the transform still samples
    uvtr = UVTRViewTransform(TINY_GRID, in_channels=1, out_channels=1, depth_bins=(1.0, 4.0, 1.0))
    out = lc.transform_coverage(uvtr, _one_camera(), (1, 2), (2, 2), [(1, 1)])
    assert out["overall"] == {"fraction": None, "in_view": 0, "covered": 0}
    assert out["reached_outside_view"] == 9


def test_denser_frustum_never_covers_fewer_voxels():
    world = SyntheticWorld(image_size=(64, 128))
    l2i = torch.from_numpy(world.rig.lidar2img).float()
    vt = _lss(VolumeGrid([-32.0, -32.0, -3.0, 32.0, 32.0, 3.0], [1.0, 1.0, 1.5]), bins=(1.0, 60.0, 0.5))
    rows = []
    for stride in (32, 16, 8, 4):
        out = lc.transform_coverage(vt, l2i, (64, 128), (64, 128), [(64 // stride, 128 // stride)])
        rows.append([out["overall"]["covered"]] + [b["covered"] for b in out["bands"].values()])
    for coarse, fine in itertools.pairwise(rows):
        assert all(f >= c for f, c in zip(fine, coarse)), (coarse, fine)  # overall and every band
    assert rows[-1][0] > 2 * rows[0][0]  # and the denser frustum does reach more


def test_level_strides_and_sizes_follow_the_config():
    cfg = OmegaConf.create({"encoder": {"out_indices": [1, 2, 3]}, "fpn": {"start_level": 0}})
    assert lc.level_strides(cfg) == [8, 16, 32]
    cfg = OmegaConf.create({"encoder": {"out_indices": [0, 1, 2, 3]}, "fpn": {"start_level": 1, "num_outs": 4}})
    assert lc.level_strides(cfg) == [8, 16, 32, 64]
    assert lc.level_sizes((96, 192), [8, 64]) == [(12, 24), (2, 3)]


def test_bad_input_is_refused_in_one_line():
    with pytest.raises(ValueError, match="Conv2d is not a lifting transform"):
        lc.depth_range(torch.nn.Conv2d(1, 1, 1))
    uvtr = UVTRViewTransform(TINY_GRID, in_channels=1, out_channels=1, depth_bins=(1.0, 4.0, 1.0), num_convs=1)
    with pytest.raises(ValueError, match="num_convs: expected 0"):
        lc.reached_mask(uvtr, _one_camera(), (2, 2), [(1, 1)])
    with pytest.raises(ValueError, match="expected the synthetic world"):
        lc.camera_rig(OmegaConf.create({"data": {"_target_": "NuScenesDataModule"}}))


def test_main_at_the_test_preset_writes_json(tmp_path):
    out = tmp_path / "lift.json"
    result = lc.main(["--presets", "test", "--transforms", "lss_aspp", "uvtr", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(result))
    assert [r["view_transform_option"] for r in data["rows"]] == ["lss_aspp", "uvtr"]
    lss, uvtr = data["rows"]
    assert lss["image_size"] == [32, 56] and lss["padded_size"] == [32, 64] and lss["strides"] == [8]
    assert lss["feature_hw"] == [[4, 8]] and uvtr["strides"] == [4, 8, 16, 32]
    assert uvtr["overall"]["fraction"] == 1.0 and 0 < lss["overall"]["fraction"] <= 1
    assert set(lss["bands"]) == {"0-10", "10-20", "20-32", "32-54"}
    assert 0 < data["cpu_min_0_32"] <= 1
    assert data["cpu_min_0_32"] == min(data["cpu_default"]["bands"][b]["fraction"] for b in lc.TARGET_BANDS)
