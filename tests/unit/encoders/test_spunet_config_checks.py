"""Start-of-run checks of the LiDAR encoder's input stride: powers of two only for the VoxelNet; SpUNet-v1m1 takes
any ints (the paper fine-tune's exact 0.05 m grid), with its neck and the mask block named when they do not fit."""
from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from tests.conftest import compose_config
from unipad.app.config_checks import check_config


def test_paper_spunet_segmentation_is_pointcepts_exact_0_05_m_grid(tmp_path):
    cfg = compose_config(["experiment=paper_segmentation_lidar_spunet"], run_dir=tmp_path)
    check_config(cfg)
    assert list(cfg.encoder.input_stride) == [12, 12, 32]
    assert [v / s for v, s in zip(cfg.grid.voxel_size, cfg.encoder.input_stride)] == pytest.approx([0.05] * 3)


def test_paper_spunet_pretraining_masks_voxels_for_the_token(tmp_path):
    cfg = compose_config(["experiment=paper_pretrain_lidar_spunet"], run_dir=tmp_path)
    check_config(cfg)
    mask = OmegaConf.to_container(cfg.branches.lidar.mask, resolve=True)
    assert mask == {"_target_": "unipad.masking.voxel_random.RandomVoxelMask", "ratio": 0.8,
                    "block_size": [8, 8, 8], "keep_masked": True}


@pytest.mark.parametrize("overrides,match", [
    # any ints for the SpUNet; its neck levels must tile the stride (preset=test: neck_scales 2)
    (["encoder=spunet_v1m1", "encoder.input_stride=[3,3,3]"],
     r"^encoder\.neck_scales=2: decoder level 1 \(2 input voxels per axis\) does not divide input_stride=\[3, 3, 3\]$"),
    (["encoder.input_stride=[12,12,32]"],
     r"^encoder\.input_stride=\[12, 12, 32\]: expected powers of two for LidarVoxelEncoder .*encoder=spunet_v1m1"),
    (["encoder=spunet_v1m1", "encoder.input_stride=[0,2,2]"], r"^encoder\.input_stride=\[0, 2, 2\]: expected 3 positive"),
    (["encoder=spunet_v1m1", "encoder.input_stride=[12,12,32]", "encoder.neck_scales=1", "mask.block_size=[8,8,32]"],
     r"^mask\.block_size\.x=8: expected a multiple of encoder\.input_stride\.x=12"),
    (["encoder=spunet_v1m1", "mask=voxel_random", "mask.block_size=[6,4,4]"],  # 3 unified voxels do not tile 16
     r"^mask\.block_size\.x=6: 3 unified voxels per block do not divide the unified grid's 16 along x$"),
    (["modality=fusion", "lidar_mask.block_size=[3,2,2]"],
     r"^lidar_mask\.block_size\.x=3: expected a multiple of lidar_encoder\.input_stride\.x=2"),
])
def test_what_a_user_can_still_get_wrong_fails_with_one_line(overrides, match, tmp_path):
    cfg = compose_config(["preset=test", *overrides], run_dir=tmp_path)
    with pytest.raises(ValueError, match=match) as err:
        check_config(cfg)
    assert "\n" not in str(err.value)


def test_spunet_takes_a_non_power_of_two_stride(tmp_path):
    check_config(compose_config(["preset=test", "encoder=spunet_v1m1", "encoder.input_stride=[3,6,2]",
                                 "encoder.neck_scales=1", "mask=voxel_random"], run_dir=tmp_path))
