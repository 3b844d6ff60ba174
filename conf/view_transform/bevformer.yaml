# BEVFormer-style spatial cross-attention: one learned query per voxel, deformable sampling around the
# projected voxel centre, averaged over the cameras that see it.
_target_: unipad.view_transforms.bevformer.BEVFormerViewTransform
grid: ${grid}
in_channels: ${fpn.out_channels}
embed_dims: 64
num_heads: 4
num_points: 4
num_levels: ${fpn.num_outs}   # attend over every FPN level
num_layers: 1
out_channels: ${fpn.out_channels}
