# BEVDepth: LSS with a camera-aware depth net (depth supervision weight in task.loss_weights when used).
_target_: unipad.view_transforms.bevdepth.BEVDepthViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
out_channels: ${fpn.out_channels}
depth_bins: [1.0, 60.0, 0.5]
level: 0
mlp_hidden: 64
num_convs: 0
