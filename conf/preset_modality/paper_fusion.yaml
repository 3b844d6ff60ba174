# @package _global_
# preset=paper, modality=fusion: LiDAR encoder sizes (see paper_lidar); the camera side as paper_camera
# (fpn and view_transform default to stage4 / lss_aspp at this preset, see conf/modality/fusion.yaml).
lidar_encoder:
  input_stride: [8, 8, 8]
  channels: [16, 32, 64, 128]
encoder:
  frozen_stages: 1        # image backbone: stem + stages 0-1 frozen (official; meant with encoder.weights)
fpn:
  out_channels: 256       # 768 -> 256 (official)
