# Per-voxel random mask (unipad/masking/voxel_random.py): 80 % of each frame's input voxels, kept at their sites with
# the encoder's learnable mask token as their features (PonderV2's substitution; needs encoder=spunet_v1m1), or
# dropped with keep_masked=false (UniPAD's SpUNetBase).
_target_: unipad.masking.voxel_random.RandomVoxelMask
ratio: 0.8
block_size: ${encoder.input_stride}   # cell of the masked map the branch reports (one unified voxel), not the unit masked
keep_masked: true
