# The renderers' neural field: trilinear lookup of the volume + SDF MLP + RGB MLP (paper: SDF 6 x 16, RGB 4 x 16).
# Each renderer pulls it in as renderer.field: override as renderer.field.sdf_layers=4 etc.
_target_: unipad.fields.sdf_field.SDFField
in_channels: ${neck.out_channels}
sdf_layers: 6
sdf_width: 16
geo_feat_dim: 16
rgb_layers: 4
rgb_width: 16
softplus_beta: 100.0
lookup: fast        # "reference" = plain autograd trilinear lookup (slow; for checks)
