# @package _global_
# Joint LiDAR + camera pre-training into one fused volume (summed), RGB + depth loss.
# `encoder` is the image backbone here; the LiDAR backbone is `lidar_encoder` (sparse) + `lidar_dense` (the dense
# 3D stage, as in modality=lidar), its mask `lidar_mask`. Without the dense stage:
# branches.lidar.dense=null lidar_encoder.out_channels=${view_transform.out_channels}.
defaults:
  - /encoder@lidar_encoder: voxelnet
  - /dense3d@lidar_dense: second3d
  - /mask@lidar_mask: point_blocks
  - /fpn: stage2             # one stride-8 output for the LSS lift (experiment=paper_*: stage4, official)
  - /view_transform: lss_aspp   # the paper's LSS lift (experiment=paper_*: lss_aspp_official)
  - /fuser: sum          # or fuser=concat
  - override /encoder: convnext_s
  - override /mask: image_patches
  - override /rays: depth_aware_rgb
  - override /scheduler: warmup_cosine

lidar_dense:
  in_channels: ${lidar_encoder.out_channels}
  out_channels: ${view_transform.out_channels}   # the volumes are summed
lidar_mask:
  block_size: ${lidar_encoder.input_stride}
neck:
  in_channels: ${view_transform.out_channels}
# the modality's encoder branches; every task builds its model from them (masks are null when fine-tuning)
branches:
  lidar:
    _target_: unipad.encoders.lidar_branch.LidarBranch
    grid: ${grid}
    encoder: ${lidar_encoder}
    input_stride: ${lidar_encoder.input_stride}
    mask: ${lidar_mask}
    point_features: ${lidar_encoder.in_channels}
    dense: ${lidar_dense}
    zero_masked: false
    max_points_per_voxel: null   # the official hard voxelisation's caps (preset=paper: 10 and [120000, 160000])
    max_voxels: null             # [training, evaluation] input voxels per frame
  camera:
    _target_: unipad.encoders.camera_branch.CameraBranch
    grid: ${grid}
    backbone: ${encoder}
    fpn: ${fpn}
    view_transform: ${view_transform}
    mask: ${mask}
    grid_mask: null          # GridMask on the normalised images in training (the camera detection recipes set it)
