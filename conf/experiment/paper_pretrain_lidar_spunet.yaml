# @package _global_
# paper_pretrain_lidar with the segmentation network (Pointcept SpUNet-v1m1 at its full widths) as the LiDAR encoder,
# the pre-training of Table 2: the whole U-Net pre-trained, its output mean-pooled into the unified volume (as the
# official UniPAD / PonderV2 outdoor model), then the dense 3D stage and the render head of paper_pretrain_lidar.
# Input voxels: the paper's 0.075 x 0.075 x 0.2 m (the paper preset's input_stride). Masking (conf/mask/voxel_random):
# 80 % of the input voxels at random, kept in the U-Net with the encoder's learnable mask token as their features.
# UniPAD's SpUNetBase (projects/mmdet3d_plugin/models/pts_encoder/sparse_unet.py) masks single voxels at random but
# drops them (its registered token `mtoken` goes unused); PonderV2's nuScenes pre-training
# (ponder/models/ponder/ponder_outdoor_base.py, configs/nuscenes/pretrain-ponder-spunet-v1m1-0-base.py: mask ratio
# 0.8, size 8, channel 4) keeps them and writes its token into their input features, there for blocks of 8 grid
# voxels. mask.keep_masked=false: UniPAD's dropping; mask=point_blocks: the branch's blocks.
#   python train.py experiment=paper_pretrain_lidar_spunet data=nuscenes data.root=...
defaults:
  - paper_pretrain_lidar
  - override /task: pretrain
  - override /modality: lidar
  - override /preset: paper
  - override /encoder: spunet_v1m1
  - override /mask: voxel_random
  - _self_

encoder:
  in_channels: 4                 # Pointcept's coord + strength
  channels: [32, 64, 128, 256]
  blocks_per_stage: [2, 3, 4, 6]
  neck_scales: 1
  out_channels: 96
