# Pointcept's SpUNet-v1m1 (pointcept/models/sparse_unet/spconv_unet_v1m1_base.py), the paper's segmentation network
# (Table 2), as the LiDAR encoder: the whole U-Net, its output mean-pooled into the unified grid (as the official
# UniPAD / PonderV2 outdoor pre-training). Fine-tune: experiment=segmentation_lidar_spunet (task.unet on this U-Net).
# The LiDAR preset files shrink channels / blocks_per_stage / neck_scales / out_channels / input_stride as for
# voxelnet; the longer lists below then lose their deepest stages (preset=paper: experiment=paper_*_spunet).
# It holds a learnable mask token (`mtoken`, [1, in_channels]) that mask=voxel_random (keep_masked) writes into the
# masked voxels' input features; unused otherwise.
_target_: unipad.encoders.spunet_v1m1.SpUNetV1m1Encoder
pc_range: ${grid.pc_range}
voxel_size: ${grid.voxel_size}   # the unified (output) voxel
input_stride: [8, 8, 8]          # input voxels per unified voxel (any ints; the paper preset's 0.075 x 0.075 x 0.2 m)
in_channels: 4                   # x, y, z, intensity
base_channels: 32                # stem: SubM 5^3
channels: [32, 64, 128, 256]     # down stages: SparseConv3d k2 s2 + basic blocks
blocks_per_stage: [2, 3, 4, 6]
decoder_channels: [256, 128, 96, 96]   # up stages, deepest first: inverse conv + skip concat + basic blocks
decoder_blocks: [2, 2, 2, 2]
neck_scales: 1                   # decoder levels mean-pooled into the volume, finest first (1 = the U-Net output)
out_channels: 96                 # width of the volume (a Linear after the pooling)
backend: auto                    # auto = spconv on CUDA when installed, else torch-native
bn_momentum: 0.01                # Pointcept's; the CPU presets use 0.1
