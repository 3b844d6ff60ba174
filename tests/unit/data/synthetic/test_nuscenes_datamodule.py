"""data=synthetic_nuscenes: export once (cached by key), then read through the nuScenes DataModule."""
import pytest

from unipad.data.synthetic.nuscenes_datamodule import SyntheticNuScenesDataModule, ensure_export, export_key
from unipad.data.synthetic.world import SyntheticWorld


@pytest.fixture(scope="module")
def world():
    return SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128)


def test_export_is_cached_by_key_and_read_back(world, tmp_path):
    root = ensure_export(world, tmp_path, seed=0, train_scenes=1, val_scenes=1, frames_per_scene=2, version="v1.0-mini")
    stamp = (root / "export_info.json").stat().st_mtime_ns
    again = ensure_export(world, tmp_path, seed=0, train_scenes=1, val_scenes=1, frames_per_scene=2,
                          version="v1.0-mini")
    assert again == root and (root / "export_info.json").stat().st_mtime_ns == stamp  # reused, not rewritten
    assert export_key(world, 1, 1, 1, 2, "v1.0-mini") != export_key(world, 0, 1, 1, 2, "v1.0-mini")

    dm = SyntheticNuScenesDataModule(world, str(tmp_path), seed=0, train_scenes=1, val_scenes=1, frames_per_scene=2,
                                     sweeps=1, cache_dir=None, progress=False)
    dm.setup()
    assert dm.root == root and len(dm.train_set) == 2 and len(dm.val_set) == 2
    sample = dm.val_set[0]
    assert sample["sample_token"] and sample["images"].shape[-2:] == (32, 56)


def test_root_is_not_a_user_key(world, tmp_path):
    with pytest.raises(ValueError, match=r"data.root='/x': data=synthetic_nuscenes exports its own root"):
        SyntheticNuScenesDataModule(world, str(tmp_path), root="/x")


def test_trainval_export_holds_more_scenes_than_mini_and_reads_its_custom_splits(world, tmp_path):
    """A pool larger than mini's 8 + 2 scenes: official train / val names, read by the export's splits.json."""
    with pytest.raises(ValueError, match="at most 8 train and 2 val scenes .*v1.0-trainval"):
        SyntheticNuScenesDataModule(world, str(tmp_path), train_scenes=9, val_scenes=1, frames_per_scene=1)
    dm = SyntheticNuScenesDataModule(world, str(tmp_path), seed=0, train_scenes=9, val_scenes=4, frames_per_scene=1,
                                     version="v1.0-trainval", sweeps=1, cameras=[], load_images=False,
                                     cache_dir=None, progress=False)
    dm.setup()
    assert (dm.train_split, dm.val_split) == ("synthetic_train", "synthetic_val")
    assert len(dm.train_set) == 9 and len(dm.val_set) == 4
    assert export_key(world, 0, 9, 4, 1, "v1.0-trainval") != export_key(world, 0, 9, 4, 1, "v1.0-mini")
