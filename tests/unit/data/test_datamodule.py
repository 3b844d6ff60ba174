"""Dataset, cache, collate and DataModule of the synthetic world."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from unipad.data.collate import collate_frames
from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET, SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld
from unipad.types import SensorBatch

H, W = 32, 56


def tiny_world(**kw) -> SyntheticWorld:
    return SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=30, **kw)


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return tiny_world()


@pytest.fixture(scope="module")
def samples(world):
    ds = SyntheticDataset(world, seed=0, scenes=[0, 5], frames_per_scene=2)
    return [ds[0], ds[3]]


def test_dataset_indexing_and_types(world, samples):
    ds = SyntheticDataset(world, seed=0, scenes=[0, 5], frames_per_scene=2)
    assert len(ds) == 4 and ds.locate(3) == (5, 1) and ds.locate(-1) == (5, 1)
    with pytest.raises(IndexError):
        ds.locate(4)
    s = samples[1]
    assert s["scene"] == "syn-0-00005" and s["frame"] == 1 and s["timestamp"] == pytest.approx(0.5)
    assert s["images"].dtype == torch.float32 and s["images"].shape == (6, 3, H, W)
    assert 0.0 <= float(s["images"].min()) and float(s["images"].max()) <= 1.0
    assert s["points"].dtype == torch.float32 and s["points"].shape[1] == 6
    assert s["point_labels"].dtype == torch.long and s["boxes"].dtype == torch.float32
    assert s["lidar2world"].dtype == torch.float64
    fresh = world.frame(0, 5, 1)
    np.testing.assert_array_equal(s["points"].numpy(), fresh["points"])
    np.testing.assert_allclose(s["images"].numpy() * 255.0, fresh["images"], atol=1e-3)


def test_collate_shapes(samples):
    b = collate_frames(samples)
    assert isinstance(b, SensorBatch) and b.batch_size == 2
    n0, n1 = len(samples[0]["points"]), len(samples[1]["points"])
    assert b.points.shape == (n0 + n1, 6) and b.points_batch.shape == (n0 + n1,)
    assert (b.points_batch[:n0] == 0).all() and (b.points_batch[n0:] == 1).all()
    assert torch.equal(b.points[n0:], samples[1]["points"])
    assert b.point_labels.shape == (n0 + n1,)
    assert b.images.shape == (2, 6, 3, H, W) and b.image_hw == b.image_size == (H, W)
    assert b.lidar2img.shape == b.cam2lidar.shape == (2, 6, 4, 4) and b.depth_maps.shape == (2, 6, H, W)
    assert [x.shape[1] for x in b.boxes] == [9, 9] and [len(x) for x in b.box_labels] == [len(x) for x in b.boxes]
    m = b.meta[1]
    assert m["scene"] == "syn-0-00005" and m["frame"] == 1 and m["lidar2world"].shape == (4, 4)
    assert m["cam_names"][0] == "CAM_FRONT" and "num_lidar_pts" in m and "intrinsics" in m
    assert "points" not in m and "images" not in m and "image_size" not in m


def test_collate_accepts_numpy_and_lidar_only():
    pts = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
    b = collate_frames([{"points": pts, "scene": "a"}, {"points": torch.from_numpy(pts[:3]), "scene": "b"}])
    assert b.images is None and b.point_labels is None and b.points.shape == (13, 4)
    assert b.boxes[0].shape == (0, 9) and b.meta[1] == {"scene": "b"}


def test_collate_rejects_bad_input(samples):
    good = dict(samples[0])
    with pytest.raises(ValueError, match="non-empty list"):
        collate_frames([])
    bad = dict(good, points=good["points"].clone())
    bad["points"][3, 1] = float("nan")
    with pytest.raises(ValueError, match="sample 1 key 'points'.*NaN"):
        collate_frames([good, bad])
    with pytest.raises(ValueError, match="key 'points'.*empty"):
        collate_frames([dict(good, points=torch.zeros(0, 6), point_labels=torch.zeros(0, dtype=torch.long))])
    with pytest.raises(ValueError, match="key 'images'"):
        collate_frames([good, dict(good, images=good["images"][:, :, :-1])])
    with pytest.raises(ValueError, match="key 'point_labels'"):
        collate_frames([dict(good, point_labels=good["point_labels"][:-1])])
    with pytest.raises(ValueError, match="key 'boxes'"):
        collate_frames([dict(good, boxes=torch.zeros(2, 7))])
    no_labels = {k: v for k, v in good.items() if k != "point_labels"}
    with pytest.raises(ValueError, match="'point_labels' is missing in sample 1"):
        collate_frames([good, no_labels])
    with pytest.raises(ValueError, match="key 'lidar2img'"):
        collate_frames([dict(good, lidar2img=good["lidar2img"][:5])])


def test_cache_round_trip_and_invalidation(world, tmp_path):
    cached = SyntheticDataset(world, seed=0, scenes=[2], frames_per_scene=2, cache_dir=str(tmp_path))
    first = cached[1]
    files = sorted(os.listdir(tmp_path))
    assert len(files) == 1 and files[0].endswith(".npz") and not any(f.startswith(".tmp") for f in files)
    again = SyntheticDataset(tiny_world(), seed=0, scenes=[2], frames_per_scene=2, cache_dir=str(tmp_path))
    path = again.cache_path(2, 1)
    assert os.path.exists(path)
    mtime = os.path.getmtime(path)
    from_cache = again[1]
    assert os.path.getmtime(path) == mtime  # read, not rewritten
    fresh = SyntheticDataset(world, seed=0, scenes=[2], frames_per_scene=2)[1]
    assert from_cache.keys() == fresh.keys() == first.keys()
    for k, v in fresh.items():
        got = from_cache[k]
        if isinstance(v, torch.Tensor):
            assert got.dtype == v.dtype and torch.equal(got, v), k
        else:
            assert type(got) is type(v) and got == v, k
    # another config or seed never reads that file
    other = SyntheticDataset(tiny_world(max_range=50.0), seed=0, scenes=[2], frames_per_scene=2,
                             cache_dir=str(tmp_path))
    assert other.cache_path(2, 1) != path
    assert SyntheticDataset(world, 1, [2], 2, str(tmp_path)).cache_path(2, 1) != path
    assert float(other[1]["points"][:, :3].norm(dim=1).max()) <= 50.0 + 1e-3
    # a corrupt file is regenerated
    with open(path, "wb") as fh:
        fh.write(b"not a zip")
    assert torch.equal(again[1]["points"], fresh["points"])


def test_datamodule_splits_and_loaders(world):
    dm = SyntheticDataModule(world, seed=0, train_scenes=3, val_scenes=2, frames_per_scene=2, batch_size=2,
                             val_frames_per_scene=1)
    assert set(dm.train_scene_ids).isdisjoint(dm.val_scene_ids)
    assert dm.val_scene_ids == [VAL_SCENE_OFFSET, VAL_SCENE_OFFSET + 1]
    assert dm.num_cameras == 6 and dm.image_size == (H, W) and len(dm.detection_classes) == 10
    dm.setup("fit")
    assert len(dm.train_set) == 6 and len(dm.val_set) == 2
    batch = next(iter(dm.val_dataloader()))
    assert isinstance(batch, SensorBatch) and batch.images.shape == (2, 6, 3, H, W)
    assert [m["scene_index"] for m in batch.meta] == dm.val_scene_ids  # not shuffled
    train = dm.train_dataloader()
    from unipad.data.samplers import EpochShuffleSampler

    assert isinstance(train.sampler, EpochShuffleSampler) and train.collate_fn is collate_frames


def test_datamodule_bad_input(world):
    with pytest.raises(ValueError, match="train_scenes"):
        SyntheticDataModule(world, train_scenes=0)
    with pytest.raises(ValueError, match="batch_size"):
        SyntheticDataModule(world, batch_size=0)
    with pytest.raises(ValueError, match="world"):
        SyntheticDataModule({"image_size": [8, 8]})
    with pytest.raises(ValueError, match="scenes"):
        SyntheticDataset(world, 0, [1, 1], 2)
    with pytest.raises(ValueError, match="frames_per_scene"):
        SyntheticDataset(world, 0, [1], 0)


def test_workers_give_the_same_frames(world):
    """Generation depends on indices only: a worker process yields what the main process does."""
    dm = SyntheticDataModule(world, seed=0, train_scenes=1, val_scenes=1, frames_per_scene=2, batch_size=2,
                             num_workers=1)
    dm.setup()
    (batch,) = list(dm.val_dataloader())
    ref = collate_frames([dm.val_set[0], dm.val_set[1]])
    assert torch.equal(batch.points, ref.points) and torch.equal(batch.images, ref.images)
    assert torch.equal(batch.depth_maps, ref.depth_maps)
