# @package augment
# The official LiDAR / fusion fine-tune augmentation (final_ and abl_uvtr_lidar_vs0.075_finetune.py,
# final_uvtr_fusion_vs0.075_finetune.py: UnifiedRotScaleTransFlip): rotation +-0.785 rad (0.3925 x 2),
# scale 0.9..1.1, a Gaussian shift of std 0.5 m per axis, then each BEV flip with probability 0.5.
# Read by data=nuscenes / synthetic_nuscenes (data.train_transforms); e.g. augment_lidar=official_finetune.
lidar:
  _target_: unipad.data.transforms.GlobalRotScaleFlip
  rot_range: [-0.785, 0.785]
  scale_range: [0.9, 1.1]
  flip_x_prob: 0.5
  flip_y_prob: 0.5
  translation_std: [0.5, 0.5, 0.5]
