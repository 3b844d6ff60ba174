# @package augment
# The official LiDAR pre-training augmentation (uvtr_lidar_vs0.075_pretrain.py: UnifiedRotScaleTransFlip with
# rot_range +-0.3925 rad, scale 0.95..1.05 and its default flip ratios 0): rotation and scale, no flips, no shift.
# Read by data=nuscenes / synthetic_nuscenes (data.train_transforms); e.g. augment_lidar=official_pretrain.
lidar:
  _target_: unipad.data.transforms.GlobalRotScaleFlip
  rot_range: [-0.3925, 0.3925]
  scale_range: [0.95, 1.05]
  flip_x_prob: 0.0
  flip_y_prob: 0.0
  translation_std: [0.0, 0.0, 0.0]
