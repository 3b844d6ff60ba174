"""The point-range filter on the synthetic data path, and the configs that set it."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import compose_config
from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld
from unipad.data.transforms import PointRangeFilter

RANGE = [-12.0, -8.0, -1.5, 20.0, 8.0, 1.0]


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=128, n_objects=60, sweeps=2)


def inside(points: torch.Tensor, box=RANGE) -> torch.Tensor:
    lo, hi = torch.tensor(box[:3]), torch.tensor(box[3:])
    return ((points[:, :3] >= lo) & (points[:, :3] < hi)).all(1)


def test_no_point_outside_the_range_reaches_a_batch(world):
    dm = SyntheticDataModule(world, seed=0, train_scenes=2, val_scenes=1, frames_per_scene=2, batch_size=2,
                             point_range=RANGE, load_images=False)
    raw = SyntheticDataModule(world, seed=0, train_scenes=2, val_scenes=1, frames_per_scene=2, batch_size=2,
                              load_images=False)
    for loader, ref in ((dm.train_dataloader(), raw.train_dataloader()), (dm.val_dataloader(), raw.val_dataloader())):
        n = 0
        for batch, full in zip(loader, ref):
            assert bool(inside(batch.points).all())
            assert len(batch.points) < 0.7 * len(full.points) and not bool(inside(full.points).all())
            assert batch.point_labels.shape == batch.points_batch.shape == batch.points.shape[:1]
            n += 1
        assert n > 0


def test_labels_and_instances_stay_with_their_points(world):
    full = SyntheticDataset(world, 0, [1], 1, load_images=False)[0]
    cut = SyntheticDataset(world, 0, [1], 1, load_images=False, transform=PointRangeFilter(RANGE))[0]
    keep = inside(full["points"])
    assert 0 < int(keep.sum()) < len(keep)
    for k in ("points", "point_labels", "point_instances"):
        assert torch.equal(cut[k], full[k][keep]), k
    assert (cut["point_labels"] > 0).any() and (cut["point_instances"] > 0).any()  # real labels survive
    assert torch.equal(cut["num_lidar_pts"], full["num_lidar_pts"])  # box counts stay the generator's
    assert torch.equal(cut["boxes"], full["boxes"])


def test_filter_is_not_part_of_the_cached_frame(world, tmp_path):
    cut = SyntheticDataset(world, 0, [1], 1, cache_dir=str(tmp_path), load_images=False,
                           transform=PointRangeFilter(RANGE))
    full = SyntheticDataset(world, 0, [1], 1, cache_dir=str(tmp_path), load_images=False)
    assert cut.cache_path(1, 0) == full.cache_path(1, 0)
    a, b = cut[0], full[0]  # b is read from the file that a wrote
    assert len(a["points"]) < len(b["points"]) and torch.equal(a["points"], b["points"][inside(b["points"])])


def test_configs_filter_to_the_grid_except_segmentation():
    for data in ("synthetic", "nuscenes", "synthetic_nuscenes"):
        for modality, images in (("lidar", False), ("camera", True), ("fusion", True)):
            c = compose_config(["preset=test", f"data={data}", f"modality={modality}"])
            assert list(c.data.point_range) == list(c.grid.pc_range), (data, modality)
            assert c.data.load_images is images, (data, modality)  # LiDAR runs read calibrations only
    for data in ("synthetic", "nuscenes", "synthetic_nuscenes"):
        c = compose_config(["preset=test", "task=segmentation", f"data={data}"])
        assert c.data.point_range is None, data
    assert compose_config(["preset=paper"]).data.world.sweeps == 10
    for preset in ("cpu", "test"):
        assert compose_config([f"preset={preset}"]).data.world.sweeps == 1


def test_segmentation_model_scores_points_outside_the_grid():
    """With no filter the U-Net still gives every point a voxel (clamped onto the boundary)."""
    from unipad.encoders.spunet import voxelize_with_point_index
    from unipad.geometry import VolumeGrid

    grid = VolumeGrid([-4.0, -4.0, -2.0, 4.0, 4.0, 2.0], [1.0, 1.0, 1.0])
    pts = torch.tensor([[0.5, 0.5, 0.5, 10.0], [40.0, -90.0, 7.0, 20.0], [-4.5, 3.9, -3.0, 30.0]])
    voxels, row = voxelize_with_point_index(pts, torch.zeros(3, dtype=torch.long), grid, 1)
    assert row.shape == (3,) and bool((row >= 0).all()) and len(voxels.coords) == 3
    np.testing.assert_array_equal(voxels.coords[row[1]].tolist(), [0, 3, 0, 7])  # (b, z, y, x) at the corner


@pytest.mark.parametrize("bad", [[0, 0, 0, 0, 1, 1], [1, 2, 3], "range", 5.0])
def test_bad_point_range_is_one_line_naming_the_key(world, bad):
    with pytest.raises(ValueError, match=r"^point_range=.*: expected \(x0, y0, z0, x1, y1, z1\) in metres with min < max"):
        SyntheticDataModule(world, point_range=bad)
