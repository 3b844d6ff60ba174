# UVTR-style: voxel centres projected into every view and level, bilinear features x a depth-scaling
# factor (conv + softmax over depth bins, sampled at the voxel's depth); summed over cameras.
_target_: unipad.view_transforms.uvtr.UVTRViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
out_channels: ${fpn.out_channels}
levels: null                   # FPN levels sampled (summed); null = every level (4 with fpn=default)
depth_bins: [1.0, 60.0, 1.0]   # [min, max, step] metres
depth_kernel: 1
num_convs: 0                   # no learnable 3D convs in pre-training (official)
camera_reduce: sum
