# @package augment
# gt_paste=official as the official final LiDAR fine-tune runs it: UnifiedObjectSample "# comment this for the last
# 5 epoch" (final_uvtr_lidar_vs0.075_finetune.py), i.e. no paste in the last 5 epochs of trainer.max_epochs (a step
# budget, trainer.max_epochs=-1, is refused). Each item's epoch comes from the train loader (exact on resume).
defaults:
  - official
  - _self_

object_paste:
  stop_epochs_before_end: 5
  max_epochs: ${trainer.max_epochs}
