"""The 2D stages' image pool: per-pixel classes from the synthetic cameras, one camera image per item."""
import numpy as np
import pytest

from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.image_pool import ImagePoolDataModule, ImagePoolDataset
from unipad.data.synthetic.world import SyntheticWorld


@pytest.fixture(scope="module")
def world():
    return SyntheticWorld(image_size=(24, 40), lidar_azimuth_steps=32, n_objects=20)


def test_semantic_maps_match_depth_and_classes(world):
    frame = world.frame(1000, 0, 0, semantics=True)
    sem, depth = frame["semantic_maps"], frame["depth_maps"]
    assert sem.shape == depth.shape == (6, 24, 40) and sem.dtype == np.uint8
    assert np.array_equal(sem == 0, depth == 0)  # 0 = sky = no hit
    assert set(np.unique(sem)) - {0} <= set(range(1, 17))
    plain = world.frame(1000, 0, 0)
    assert "semantic_maps" not in plain and np.array_equal(plain["images"], frame["images"])


def test_semantic_frames_are_cached_apart(world, tmp_path):
    plain = SyntheticDataset(world, 1000, [0], 1, str(tmp_path))
    sem = SyntheticDataset(world, 1000, [0], 1, str(tmp_path), load_semantics=True)
    assert plain.cache_key(0, 0) != sem.cache_key(0, 0) and "-sem-" in sem.cache_path(0, 0)
    assert "semantic_maps" in sem.load_frame(0) and "semantic_maps" in sem.load_frame(0)  # generated, then read
    with pytest.raises(ValueError, match="load_semantics=true needs load_images=true"):
        SyntheticDataset(world, 1000, [0], 1, None, load_images=False, load_semantics=True)


def test_pool_items_and_loader(world):
    frames = SyntheticDataset(world, 1000, [0, 1], 2, None, load_semantics=True)
    pool = ImagePoolDataset(frames)
    assert len(pool) == 2 * 2 * 6
    item = pool[7]  # frame 1, camera 1
    ref = frames.load_frame(1)
    assert item["camera"] == 1 and item["image"].shape == (3, 24, 40)
    assert np.array_equal(item["semantic"].numpy(), ref["semantic_maps"][1])
    with pytest.raises(ValueError, match="load_semantics=True"):
        ImagePoolDataset(SyntheticDataset(world, 1000, [0], 1, None))
    dm = ImagePoolDataModule(world, train_scenes=1, frames_per_scene=1, val_frames_per_scene=1, batch_size=4)
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (4, 3, 24, 40) and batch["semantic"].shape == (4, 24, 40)
    assert dm.val_set.frames.scenes == [10_000] and dm.seed == 1000
