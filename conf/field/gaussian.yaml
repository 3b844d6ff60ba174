# The Gaussian renderer's field: trilinear lookup at the anchors + an MLP predicting one 3D Gaussian per anchor.
# Pulled in by renderer=gaussian as renderer.field: override as renderer.field.width=64 etc.
_target_: unipad.fields.gaussian_field.GaussianField
in_channels: ${neck.out_channels}
layers: 2           # hidden Linear + ReLU layers
width: 16          # the paper's MLP width (SDF 6 x 16, RGB 4 x 16)
max_offset: 0.5     # largest offset from the anchor, voxels per axis
min_scale: 0.05     # standard deviations in [min_scale, max_scale] x the smallest voxel edge
max_scale: 1.0
init_opacity: 0.1
lookup: fast        # "reference" = plain autograd trilinear lookup (slow; for checks)
