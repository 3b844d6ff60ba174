# @package _global_
# LiDAR-only pre-training: masked points -> sparse encoder -> dense 3D stage -> volume; depth loss only.
defaults:
  - _self_                  # the groups below override this file (dense3d=none replaces the dense stage)
  - /dense3d: second3d      # dense3d=none: the sparse encoder's volume alone (ablation)
  - override /encoder: voxelnet
  - override /mask: point_blocks
  - override /rays: camera_or_lidar
  - override /scheduler: one_cycle

# the modality's encoder branches; every task builds its model from them (masks are null when fine-tuning)
branches:
  lidar:
    _target_: unipad.encoders.lidar_branch.LidarBranch
    grid: ${grid}
    encoder: ${encoder}
    input_stride: ${encoder.input_stride}
    mask: ${mask}
    point_features: ${encoder.in_channels}
    dense: ${dense3d}
    zero_masked: false       # true: masked blocks set to zero in the branch output (ablation)
    max_points_per_voxel: null   # the official hard voxelisation's caps (preset=paper: 10 and [120000, 160000])
    max_voxels: null             # [training, evaluation] input voxels per frame
# LiDAR pre-training renders camera rays but never looks at the images: load calibrations only
data:
  load_images: false
# the projection reads the branch's volume: the dense stage's output
neck:
  in_channels: ${dense3d.out_channels}
