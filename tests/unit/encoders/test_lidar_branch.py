"""The LiDAR branch: masked input is dropped; the dense stage fills masked voxels (zeroing is an ablation)."""
import pytest
import torch

from unipad.encoders.dense3d import DenseStage3D
from unipad.encoders.lidar_branch import LidarBranch
from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder
from unipad.geometry import VolumeGrid, points_in_voxel_mask
from unipad.masking.point_blocks import BlockPointMask
from unipad.necks.projection import VolumeProjection
from unipad.types import SensorBatch, VoxelVolume

RANGE = [-8.0, -8.0, -2.0, 8.0, 8.0, 2.0]
UNIFIED = [2.0, 2.0, 2.0]


def _batch(n=4000, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, 3, generator=g) * 15.8 - torch.tensor([7.9, 7.9, 1.9])
    pts[:, 2] = pts[:, 2] * 0.9  # keep inside the z range
    points = torch.cat([pts, torch.rand(n, 1, generator=g)], 1)
    return SensorBatch(points=points, points_batch=(torch.arange(n) >= n // 2).long(), meta=[{}, {}])


def _branch(ratio=0.5, dense=False, zero_masked=False):
    grid = VolumeGrid(RANGE, UNIFIED)
    enc = LidarVoxelEncoder(RANGE, UNIFIED, input_stride=[2, 2, 2], in_channels=4, channels=[8, 16], out_channels=8,
                            blocks_per_stage=1, neck_scales=2, backend="torch")
    stage = DenseStage3D(8, channels=[8, 16], layers=[1, 1], strides=[1, 2], out_channels=8) if dense else None
    return LidarBranch(grid, enc, input_stride=[2, 2, 2], mask=BlockPointMask(ratio, [2, 2, 2]), point_features=4,
                       dense=stage, zero_masked=zero_masked)


def test_zero_masked_ablation_zeroes_masked_voxels_only():
    torch.manual_seed(0)
    branch = _branch(zero_masked=True)
    out = branch(_batch(), torch.Generator().manual_seed(1))
    assert out.volume.features.shape == (2, 8, 2, 8, 8)
    assert out.masked.shape == (2, 2, 8, 8)
    assert 0.3 < out.masked.float().mean() < 0.7  # every unified voxel holds points here
    feats = out.volume.features.abs().sum(1)  # [B, Z, Y, X]
    assert (feats[out.masked] == 0).all()
    assert (feats[~out.masked] > 0).float().mean() > 0.9


def test_zero_masked_acts_before_the_dense_stage():
    """With the dense stage the zeroing is on its input: the output at masked voxels is filled (never
    exactly zero, so zeros cannot mark the occupied masked blocks), and the stage sees zeros there."""
    torch.manual_seed(0)
    branch = _branch(dense=True, zero_masked=True)
    seen = {}
    branch.dense.register_forward_pre_hook(lambda m, args: seen.setdefault("input", args[0].detach()))
    out = branch(_batch(), torch.Generator().manual_seed(1))
    assert (seen["input"].abs().sum(1)[out.masked] == 0).all()
    assert (out.volume.features.abs().sum(1)[out.masked] > 0).all()


def test_dense_stage_fills_masked_voxels_and_exports_its_part():
    torch.manual_seed(0)
    branch = _branch(dense=True)
    out = branch(_batch(), torch.Generator().manual_seed(1))
    feats = out.volume.features.abs().sum(1)
    # without zeroing the dense convs spread context into (almost) every masked unified voxel
    assert (feats[out.masked] > 0).float().mean() > 0.9
    assert set(branch.export_parts()) == {"lidar_encoder", "lidar_dense_encoder"}
    assert set(_branch().export_parts()) == {"lidar_encoder"}
    assert branch.out_channels == 8


def test_dense_stage_must_fit_the_encoder_and_the_grid():
    grid = VolumeGrid(RANGE, UNIFIED)  # 8 x 8 unified voxels in y, x
    enc = LidarVoxelEncoder(RANGE, UNIFIED, input_stride=[2, 2, 2], in_channels=4, channels=[8], out_channels=8,
                            neck_scales=1, backend="torch")
    with pytest.raises(ValueError, match="dense.in_channels=16: expected the encoder's out_channels=8"):
        LidarBranch(grid, enc, [2, 2, 2], dense=DenseStage3D(16, [8], [0], [1], 8))
    with pytest.raises(ValueError, match="total stride 16 does not divide"):
        LidarBranch(grid, enc, [2, 2, 2], dense=DenseStage3D(8, [8, 8], [0, 0], [1, 16], 8))


def test_masked_input_points_do_not_change_the_volume():
    """Changing the points inside masked blocks changes nothing: they are dropped before the encoder."""
    branch = _branch().eval()
    batch = _batch()
    a = branch(batch, torch.Generator().manual_seed(3))
    own = points_in_voxel_mask(batch.points, batch.points_batch, a.masked, branch.grid)
    assert own.any() and (~own).any()
    moved = batch.points.clone()
    moved[own, 3] = 7.0  # the intensity of masked points only (occupancy, hence the mask, is unchanged)
    b = branch(SensorBatch(points=moved, points_batch=batch.points_batch, meta=batch.meta), torch.Generator().manual_seed(3))
    assert torch.equal(a.masked, b.masked)
    assert torch.equal(a.volume.features, b.volume.features)
    # ray targets are labelled with the same lookup
    xyz = batch.points[:, :3].view(2, -1, 3)
    assert torch.equal(a.points_masked(xyz).view(-1), own)


def test_projection_keeps_grid_and_rejects_bad_layers():
    grid = VolumeGrid(RANGE, UNIFIED)
    proj = VolumeProjection(8, 32, num_layers=2)
    out = proj(VoxelVolume(torch.randn(2, 8, 2, 8, 8), grid))
    assert out.features.shape == (2, 32, 2, 8, 8) and out.grid == grid
    assert (out.features >= 0).all()  # ends in ReLU
    with pytest.raises(ValueError, match="neck.num_layers=0"):
        VolumeProjection(8, 32, num_layers=0)
