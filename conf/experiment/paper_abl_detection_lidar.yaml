# @package _global_
# The paper's LiDAR ablation fine-tune (projects/configs/unipad_abl/abl_uvtr_lidar_vs0.075_finetune.py; the
# ablations pre-train with paper_pretrain_lidar, uvtr_lidar_vs0.075_pretrain.py): the final recipe of
# paper_detection_lidar (final_uvtr_lidar_vs0.075_finetune.py) on 20 % of the training frames (load_interval=5),
# without GT-paste (no UnifiedObjectSample) and without CBGS.
defaults:
  - paper_detection_lidar                       # the paper recipe; below: where the ablation differs
  - override /task: detection
  - override /modality: lidar
  - override /gt_paste: null                    # no UnifiedObjectSample in the ablation pipeline
  - override /preset: paper
  - override /head: uvtr
  - _self_

data:
  cbgs: false                # the plain NuScenesSweepDataset (final: CBGSDataset)
  label_fraction: 0.2        # load_interval=5 (ours: a seeded nested subset)
