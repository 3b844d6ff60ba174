"""load_images=False on the synthetic world: the camera calibrations without rendering a single image."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from unipad.data.collate import collate_frames
from unipad.data.synthetic import sensors
from unipad.data.synthetic.datamodule import SyntheticDataModule
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld

H, W = 32, 56
CALIBRATION = ("intrinsics", "cam2lidar", "lidar2img")


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    return SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=128, n_objects=20)


@pytest.fixture
def no_rendering(monkeypatch):
    def render(*a, **k):
        raise AssertionError("the cameras must not be rendered with load_images=False")

    monkeypatch.setattr(sensors, "render_cameras", render)


def test_world_frame_without_images_keeps_the_calibrations(world):
    full = world.frame(0, 0, 1)
    calib = world.frame(0, 0, 1, images=False)
    assert "images" not in calib and "depth_maps" not in calib
    assert calib["cam_names"] == full["cam_names"] and calib["image_size"] == full["image_size"] == (H, W)
    for k in CALIBRATION:
        assert calib[k].dtype == full[k].dtype
        np.testing.assert_array_equal(calib[k], full[k])
    np.testing.assert_array_equal(calib["points"], full["points"])
    np.testing.assert_array_equal(calib["boxes"], full["boxes"])
    lidar_only = world.frame(0, 0, 1, cameras=False)
    assert not set(CALIBRATION + ("cam_names", "image_size", "images")) & set(lidar_only)


def test_calibration_only_batches_render_nothing(world, no_rendering):
    dm = SyntheticDataModule(world, seed=0, train_scenes=1, val_scenes=1, frames_per_scene=2, batch_size=2,
                             load_images=False)
    for loader in (dm.train_dataloader(), dm.val_dataloader()):
        batch = next(iter(loader))
        assert batch.images is None and batch.depth_maps is None
        assert batch.lidar2img.shape == batch.cam2lidar.shape == (2, 6, 4, 4)
        assert batch.image_size == batch.image_hw == (H, W)
        assert batch.meta[0]["intrinsics"].shape == (6, 3, 3) and batch.meta[0]["cam_names"][0] == "CAM_FRONT"


def test_calibration_only_lidar2img_equals_the_full_mode(world):
    full = collate_frames([SyntheticDataset(world, 0, [3], 2)[i] for i in range(2)])
    calib = collate_frames([SyntheticDataset(world, 0, [3], 2, load_images=False)[i] for i in range(2)])
    assert full.images is not None and calib.images is None and calib.depth_maps is None
    assert torch.equal(calib.lidar2img, full.lidar2img) and torch.equal(calib.cam2lidar, full.cam2lidar)
    assert calib.image_hw == full.image_hw == full.image_size == (H, W)
    assert torch.equal(calib.points, full.points)


def test_full_image_rays_of_a_calibration_only_batch(world):
    """The render panels cast every pixel of a view: the calibration-only batch gives the same rays and depths."""
    from unipad.rays.full_image import full_image_rays

    full = collate_frames([SyntheticDataset(world, 0, [3], 1)[0]])
    calib = collate_frames([SyntheticDataset(world, 0, [3], 1, load_images=False)[0]])
    full.depth_maps = None  # depth from projected LiDAR points in both
    a, hw_a = full_image_rays(full, 0, 2, downsample=4)
    b, hw_b = full_image_rays(calib, 0, 2, downsample=4)
    assert hw_a == hw_b == (H // 4, W // 4) and b.rgb is None and a.rgb is not None
    for k in ("origins", "directions", "depth", "has_depth", "valid"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def test_frame_cache_keys_the_two_modes_apart(world, tmp_path, monkeypatch):
    full = SyntheticDataset(world, 0, [4], 1, cache_dir=str(tmp_path))
    calib = SyntheticDataset(world, 0, [4], 1, cache_dir=str(tmp_path), load_images=False)
    assert full.cache_path(4, 0) != calib.cache_path(4, 0)
    a = full[0]  # rendered and cached first
    monkeypatch.setattr(sensors, "render_cameras", lambda *x, **k: pytest.fail("must not render"))
    b = calib[0]  # not served from the full frame's file, and renders nothing
    assert "images" in a and "images" not in b and "depth_maps" not in b
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in (full.cache_path(4, 0),
                                                                                    calib.cache_path(4, 0)))
    again = SyntheticDataset(world, 0, [4], 1, cache_dir=str(tmp_path), load_images=False)[0]  # from its own file
    assert again.keys() == b.keys() and again["image_size"] == (H, W)
    assert torch.equal(again["lidar2img"], a["lidar2img"])
    assert SyntheticDataset(world, 0, [4], 1, cache_dir=str(tmp_path))[0]["images"].shape == (6, 3, H, W)


def test_collate_checks_the_image_size(world):
    s = SyntheticDataset(world, 0, [0], 1, load_images=False)[0]
    with pytest.raises(ValueError, match="sample 0 key 'image_size': missing"):
        collate_frames([{k: v for k, v in s.items() if k != "image_size"}])
    with pytest.raises(ValueError, match=r"sample 1 key 'image_size': \[16, 28\] differs from sample 0's \[32, 56\]"):
        collate_frames([s, dict(s, image_size=(16, 28))])
    full = SyntheticDataset(world, 0, [0], 1)[0]
    with pytest.raises(ValueError, match=r"sample 0 key 'image_size': \[16, 28\] differs from the images'"):
        collate_frames([dict(full, image_size=(16, 28))])
    with pytest.raises(ValueError, match="key 'lidar2img' is missing in sample 1"):
        collate_frames([s, {k: v for k, v in s.items() if k != "lidar2img"}])


@pytest.mark.slow
def test_lidar_pretraining_with_camera_rays_runs_without_images(tmp_path, no_rendering):
    """preset=test pre-training with rays from the camera centres (rays=depth_aware) on calibration-only data."""
    from tests.conftest import compose_config
    from unipad.app.run import train

    cfg = compose_config(["preset=test", "data.load_images=false", "rays=depth_aware", "logger=none",
                          "callbacks.render_maps=null", "trainer.max_steps=2"], run_dir=tmp_path / "run")
    metrics = train(cfg)
    assert np.isfinite(metrics["train/loss_depth"]) and np.isfinite(metrics["val/loss_depth"])
    assert (tmp_path / "run" / "pretrained.pt").is_file()
