"""The `paper_*` experiments' augmentation, GT-paste, CBGS and test-time settings equal the official configs.

Sources (Nightmare-n/UniPAD, projects/configs/): LiDAR fine-tune = unipad_final/final_uvtr_lidar_vs0.075_finetune.py
(UnifiedObjectSample + UnifiedRotScaleTransFlip, CBGSDataset; the same global augmentation in
unipad_abl/abl_uvtr_lidar_vs0.075_finetune.py); fusion fine-tune = unipad_final/final_uvtr_fusion_vs0.075_finetune*.py;
LiDAR pre-training = unipad/uvtr_lidar_vs0.075_pretrain.py (UnifiedRotScaleTransFlip without flip ratios: their
default is 0); camera pre-training = unipad/uvtr_cam_vs0.075_pretrain.py (no augmentation); test-time augmentation =
unipad_final/final_uvtr_fusion_vs0.075_finetune_test_tta.py (MultiScaleFlipAug3D, test_cfg nms_thr 0.1, max_num 500).
Both final fine-tunes mark UnifiedObjectSample "comment this for the last 5 epoch"; the fusion one pastes image crops
(sample_2d=True, sample_method="depth", modify_points=False).
Every augmentation reaches the data only on nuScenes-format data (data=nuscenes / synthetic_nuscenes).
"""
from __future__ import annotations

import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from tests.conftest import CONF, compose_config
from unipad.augment.gt_database import OFFICIAL_MIN_POINTS, OFFICIAL_SAMPLE_GROUPS, ObjectPaste
from unipad.data.transforms import GlobalRotScaleFlip, PhotoMetricDistortion
from unipad.tasks import tta

FINETUNE = {"rot_range": (-0.785, 0.785), "scale_range": (0.9, 1.1), "flip_x_prob": 0.5, "flip_y_prob": 0.5,
            "translation_std": (0.5, 0.5, 0.5)}  # UnifiedRotScaleTransFlip, final_/abl_uvtr_lidar_vs0.075_finetune.py
PRETRAIN = {"rot_range": (-0.3925, 0.3925), "scale_range": (0.95, 1.05), "flip_x_prob": 0.0, "flip_y_prob": 0.0,
            "translation_std": (0.0, 0.0, 0.0)}  # uvtr_lidar_vs0.075_pretrain.py
PROJECT_DEFAULT = {**PRETRAIN, "flip_x_prob": 0.5, "flip_y_prob": 0.5}  # data=nuscenes without an experiment
SAMPLE_GROUPS = {"car": 2, "truck": 3, "construction_vehicle": 7, "bus": 4, "trailer": 6, "barrier": 2,
                 "motorcycle": 6, "bicycle": 6, "pedestrian": 2, "traffic_cone": 2}  # final_uvtr_lidar db_sampler


def _pick(group: str, option: str) -> str:
    """``group=option``, appended (``+``) while conf/train.yaml's defaults do not list the group."""
    listed = any(isinstance(d, dict) and group in d
                 for d in OmegaConf.to_container(OmegaConf.load(CONF / "train.yaml").defaults))
    return f"{'' if listed else '+'}{group}={option}"


def _steps(tmp_path, *overrides):
    cfg = compose_config(["data=nuscenes", "data.root=/nonexistent", *overrides], run_dir=tmp_path)
    OmegaConf.resolve(cfg)
    return cfg, [t for t in instantiate(cfg.data.train_transforms) if t is not None]


def _global(steps) -> dict | None:
    (aug,) = [t for t in steps if isinstance(t, GlobalRotScaleFlip)] or [None]
    return None if aug is None else {k: getattr(aug, k) for k in FINETUNE}


def test_paper_lidar_fine_tune_pastes_balances_and_augments_as_official(tmp_path):
    cfg, steps = _steps(tmp_path, "experiment=paper_detection_lidar")
    assert [type(t) for t in steps] == [ObjectPaste, GlobalRotScaleFlip]  # paste first, as the official pipeline
    assert _global(steps) == FINETUNE
    assert steps[0].sample_groups == SAMPLE_GROUPS == OFFICIAL_SAMPLE_GROUPS and steps[0].min_points == 5
    assert OFFICIAL_MIN_POINTS == 5
    assert (steps[0].stop_epochs_before_end, steps[0].max_epochs, steps[0].sample_2d) == (5, 20, False)  # last 5 off
    assert cfg.data.cbgs is True  # CBGSDataset
    assert cfg.task.tta_flip is False and list(cfg.task.tta_scales) == [1.0]  # TTA is an eval.py choice


# the other paper experiments pick these options (checked in their defaults lists: composing each would be slow)
EXPERIMENT_OPTIONS = {"paper_pretrain_lidar": "official_pretrain", "paper_pretrain_fusion": "official_pretrain",
                      "paper_pretrain_camera": "none", "paper_detection_camera": "none",
                      "paper_detection_fusion": "official_finetune"}  # fusion: no CBGS
GT_PASTE = {"paper_detection_fusion": ["official_fusion"]}  # the others: none


@pytest.mark.parametrize("experiment", sorted(EXPERIMENT_OPTIONS))
def test_other_paper_experiments_pick_the_official_option(experiment):
    text = OmegaConf.load(CONF / "experiment" / f"{experiment}.yaml")
    defaults = [d for d in OmegaConf.to_container(text.defaults) if isinstance(d, dict)]
    assert [d["override /augment_lidar"] for d in defaults if "override /augment_lidar" in d] == [EXPERIMENT_OPTIONS[experiment]]
    assert [d["override /gt_paste"] for d in defaults if "override /gt_paste" in d] == GT_PASTE.get(experiment, [])
    assert OmegaConf.select(text, "data.cbgs", default=False) is False


@pytest.mark.parametrize("option,want", [("official_finetune", FINETUNE), ("official_pretrain", PRETRAIN),
                                         ("none", None)])
def test_the_options_hold_the_official_values(option, want):
    node = OmegaConf.load(CONF / "augment_lidar" / f"{option}.yaml").lidar
    assert (None if node is None else _global([instantiate(node)])) == want


def test_paper_fusion_fine_tune_pastes_image_crops_as_official(tmp_path):
    cfg, steps = _steps(tmp_path, "experiment=paper_detection_fusion")
    # final_uvtr_fusion_vs0.075_finetune.py: PhotoMetricDistortionMultiViewImage, UnifiedObjectSample, then the global
    # augmentation; the paste sees the camera images before any normalisation
    assert [type(t) for t in steps] == [PhotoMetricDistortion, ObjectPaste, GlobalRotScaleFlip]
    paste = steps[1]
    assert paste.sample_2d is True and paste.sample_groups == SAMPLE_GROUPS and paste.min_points == 5
    assert (paste.stop_epochs_before_end, paste.max_epochs) == (5, 20) and cfg.data.cbgs is False
    assert cfg.data.load_images is True and len(cfg.data.cameras) == 6


def test_cpu_recipes_keep_their_default_and_offer_the_official_set(tmp_path):  # the options work from the CLI
    cfg, steps = _steps(tmp_path, "experiment=detection_lidar")
    assert _global(steps) == PROJECT_DEFAULT and len(steps) == 1 and cfg.data.cbgs is False
    cfg, steps = _steps(tmp_path, "experiment=detection_lidar", _pick("augment_lidar", "official_finetune"),
                        _pick("gt_paste", "official"), "data.cbgs=true")
    assert [type(t) for t in steps] == [ObjectPaste, GlobalRotScaleFlip] and _global(steps) == FINETUNE
    assert cfg.data.cbgs is True


def test_official_test_time_augmentation_constants():
    assert tta.OFFICIAL_TTA_SCALES == (1.0, 1.06, 0.96)  # MultiScaleFlipAug3D pts_scale_ratio
    assert (tta.MERGE_IOU, tta.MERGE_MAX_BOXES) == (0.1, 500)  # test_cfg nms_thr, max_num
    assert len(tta.variants(True, tta.OFFICIAL_TTA_SCALES)) == 3 * 4 - 1  # both BEV flips at every scale
