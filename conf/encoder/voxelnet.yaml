# SECOND/VoxelNet-style sparse 3D backbone keeping the height axis + multi-scale neck (UVTR).
_target_: unipad.encoders.lidar_voxelnet.LidarVoxelEncoder
pc_range: ${grid.pc_range}
voxel_size: ${grid.voxel_size}   # the unified (output) voxel
input_stride: [8, 8, 8]          # input voxels per unified voxel: 0.6/8 = 0.075 m, 1.6/8 = 0.2 m
in_channels: 4                   # x, y, z, intensity
channels: [16, 32, 64, 128]      # per level: stem, then one level per stride-2 stage
blocks_per_stage: 2              # residual SubM blocks per level
neck_scales: 3                   # the last n levels are brought to the unified grid and summed
out_channels: 256
backend: auto                    # auto = spconv on CUDA when installed, else torch-native
bn_momentum: 0.01                # official (SECOND); short CPU presets use 0.1 (running statistics must catch up in ~10^2 steps)
