# @package _global_
defaults:
  - /preset/paper/common      # the sizes every modality shares at this preset
  - _self_
# preset=paper, modality=fusion: the LiDAR side as paper_lidar (5 point channels, the last sparse level on the
# unified grid at 256 channels, then the official dense 3D stage); the camera side as paper_camera
# (the paper experiments pick fpn=stage4 and view_transform=lss_aspp_official).
lidar_encoder:
  in_channels: 5
  input_stride: [8, 8, 8]
  channels: [16, 32, 64, 128]
  blocks_per_stage: 2
  neck_scales: 1
  out_channels: 256
fpn:
  out_channels: 256       # 768 -> 256 (official)
branches:   # the official pts_voxel_layer (uvtr_lidar_vs0.075_pretrain.py): 10 points per voxel, 120k / 160k voxels
  lidar:
    max_points_per_voxel: 10
    max_voxels: [120000, 160000]
