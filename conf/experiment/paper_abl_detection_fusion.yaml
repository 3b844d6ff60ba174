# @package _global_
# The paper's fusion ablation fine-tune (projects/configs/unipad_abl/abl_uvtr_fusion_vs0.075_finetune.py): the
# final recipe of paper_detection_fusion (final_uvtr_fusion_vs0.075_finetune.py) for 12 epochs (final: 20) on
# 20 % of the training frames (load_interval=5). Official init: the merged LiDAR and camera ablation detectors
# (merged_abl_uvtr_fusion_vs0.075_finetune.pth; python -m unipad.artifacts.merge_exports).
defaults:
  - paper_detection_fusion                      # the paper recipe; below: where the ablation differs
  - override /task: detection
  - override /modality: fusion
  - override /preset: paper
  - override /head: uvtr
  - override /gt_paste: null                    # no UnifiedObjectSample in abl_uvtr_fusion_vs0.075_finetune.py
  - _self_

data:
  label_fraction: 0.2        # load_interval=5 (ours: a seeded nested subset)
trainer:
  max_epochs: 12             # runner max_epochs=12
