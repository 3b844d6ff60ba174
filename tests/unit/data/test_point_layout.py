"""One point layout everywhere: x, y, z, intensity, time_lag, ring; an encoder reads the first F columns."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from unipad.data.collate import collate_frames
from unipad.data.points import NUM_POINT_COLUMNS, POINT_COLUMNS, RING, TIME_LAG, keyframe_mask
from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.world import SyntheticWorld
from unipad.encoders.lidar_branch import LidarBranch
from unipad.encoders.lidar_voxelnet import LidarVoxelEncoder
from unipad.geometry import VolumeGrid
from unipad.types import SensorBatch

RANGE = [-16.0, -16.0, -3.0, 16.0, 16.0, 3.0]
UNIFIED = [2.0, 2.0, 2.0]


@pytest.fixture(scope="module")
def batch() -> SensorBatch:
    world = SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=128, n_objects=40, sweeps=2)
    dm = SyntheticDataModule(world, train_scenes=1, val_scenes=1, frames_per_scene=2, batch_size=2,
                             point_range=RANGE, load_images=False)
    assert dm.point_features == POINT_COLUMNS
    return next(iter(dm.val_dataloader()))


def test_columns_and_keyframe_mask(batch):
    assert POINT_COLUMNS == ("x", "y", "z", "intensity", "time_lag", "ring") and NUM_POINT_COLUMNS == 6
    assert (TIME_LAG, RING) == (4, 5)
    p = batch.points
    assert p.shape[1] == 6
    key = keyframe_mask(p)
    assert key.dtype == torch.bool and 0 < int(key.sum()) < len(p)
    torch.testing.assert_close(p[~key, TIME_LAG], torch.full((int((~key).sum()),), 0.05))
    assert set(p[:, RING].unique().long().tolist()) <= set(range(32)) and len(p[:, RING].unique()) > 10
    # keyframe points carry the labels, sweep points none
    assert bool((batch.point_labels[key] > 0).all()) and bool((batch.point_labels[~key] == 0).all())
    assert keyframe_mask(p.numpy()).sum() == int(key.sum())
    with pytest.raises(ValueError, match=r"points: expected \[P, 6\]"):
        keyframe_mask(np.zeros((3, 4)))


def _branch(in_channels: int) -> LidarBranch:
    torch.manual_seed(0)
    enc = LidarVoxelEncoder(RANGE, UNIFIED, input_stride=[2, 2, 2], in_channels=in_channels, channels=[8, 16],
                            out_channels=8, blocks_per_stage=1, neck_scales=2, backend="torch")
    return LidarBranch(VolumeGrid(RANGE, UNIFIED), enc, input_stride=[2, 2, 2], mask=None,
                       point_features=in_channels).eval()


def _with_points(batch: SensorBatch, points: torch.Tensor) -> SensorBatch:
    return SensorBatch(points=points, points_batch=batch.points_batch, meta=batch.meta)


@torch.no_grad()
def test_a_4_channel_encoder_sees_what_it_saw_before(batch):
    """The earlier layout was x, y, z, intensity, ring: a 4-channel encoder gets the same input and output."""
    branch = _branch(4)
    before = torch.cat([batch.points[:, :4], batch.points[:, RING:RING + 1]], 1)
    a = branch(_with_points(batch, batch.points)).volume.features
    b = branch(_with_points(batch, before)).volume.features
    assert a.abs().sum() > 0 and torch.equal(a, b)


@torch.no_grad()
def test_a_5_channel_encoder_reads_the_time_lag_not_the_ring(batch):
    branch = _branch(5)
    ref = branch(_with_points(batch, batch.points)).volume.features
    other_ring = batch.points.clone()
    other_ring[:, RING] = 31 - other_ring[:, RING]
    assert torch.equal(branch(_with_points(batch, other_ring)).volume.features, ref)
    other_lag = batch.points.clone()
    other_lag[:, TIME_LAG] += 1.0
    assert not torch.equal(branch(_with_points(batch, other_lag)).volume.features, ref)


def test_collate_keeps_the_columns_of_every_sample(batch):
    s = {"points": batch.points[batch.points_batch == 0].numpy()}
    out = collate_frames([s, s])
    assert torch.equal(out.points[: len(s["points"])], torch.from_numpy(s["points"]))
