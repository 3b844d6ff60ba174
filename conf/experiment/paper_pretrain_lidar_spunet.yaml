# @package _global_
# paper_pretrain_lidar with the segmentation network (Pointcept SpUNet-v1m1 at its full widths) as the LiDAR encoder,
# the pre-training of Table 2: the whole U-Net pre-trained, its output mean-pooled into the unified volume (as the
# official UniPAD / PonderV2 outdoor model), then the dense 3D stage and the render head of paper_pretrain_lidar.
# Input voxels: the paper's 0.075 x 0.075 x 0.2 m (the paper preset's input_stride); masking: the LiDAR branch's
# point blocks (one unified voxel, 80 %).
#   python train.py experiment=paper_pretrain_lidar_spunet data=nuscenes data.root=...
defaults:
  - paper_pretrain_lidar
  - override /task: pretrain
  - override /modality: lidar
  - override /preset: paper
  - override /encoder: spunet_v1m1
  - _self_

encoder:
  in_channels: 4                 # Pointcept's coord + strength
  channels: [32, 64, 128, 256]
  blocks_per_stage: [2, 3, 4, 6]
  neck_scales: 1
  out_channels: 96
