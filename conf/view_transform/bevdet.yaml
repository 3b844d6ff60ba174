# BEVDet / LSS: lift (depth distribution x context) to frustum points, sum-pool into the voxels.
_target_: unipad.view_transforms.lss.LSSViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
out_channels: ${fpn.out_channels}
depth_bins: [1.0, 60.0, 0.5]
level: 0
num_convs: 0
