# Dense 3D stage of the LiDAR encoder (the official SECOND3D + 3D FPN): parallel Conv3d stages with (1, 3, 3)
# kernels at y/x strides 1/2/4 on the sparse encoder's volume, brought back to the unified grid and summed.
# It fills masked and empty regions from context and is transferred to fine-tuning (part lidar_dense_encoder).
# dense3d=null drops it (the sparse encoder's volume goes to the projection as is).
_target_: unipad.encoders.dense3d.DenseStage3D
in_channels: ${encoder.out_channels}
channels: [128, 256, 512]   # per stage (official)
layers: [5, 5, 5]           # convs per stage after its strided first conv (official)
strides: [1, 2, 4]          # absolute y/x strides of the stages (official: parallel, is_cascade=False)
out_channels: 256           # the fused volume (official)
kernel: [1, 3, 3]           # (z, y, x)
cascade: false
bn_momentum: 0.01             # official; short CPU presets use 0.1 (running statistics must catch up in ~10^2 steps)
