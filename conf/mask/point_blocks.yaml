# Block-wise point mask: blocks of 8 input voxels (= one unified voxel), 80 % masked.
_target_: unipad.masking.point_blocks.BlockPointMask
ratio: 0.8
block_size: ${encoder.input_stride}
