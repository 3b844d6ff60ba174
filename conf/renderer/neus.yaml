# NeuS volume rendering of an SDF field (paper defaults: 72 + 24 samples, SDF 6 x 16, RGB 4 x 16).
_target_: unipad.renderers.neus.NeuSRenderer
in_channels: ${neck.out_channels}
sdf_layers: 6
sdf_width: 16
geo_feat_dim: 16
rgb_layers: 4
rgb_width: 16
softplus_beta: 100.0
n_samples: 72
n_importance: 24
up_sample_steps: 1
base_variance: 64.0
near: 1.0
init_variance: 0.3
alpha: sdf_diff     # the paper's consecutive-sample formula (no normals needed); "cos" = official NeuS estimator
lookup: fast        # "reference" = plain autograd trilinear lookup (slow; for checks)
single_jitter: true # one stratified jitter per ray (official) instead of one per sample
rgb_min_weight: 0.0 # > 0: evaluate colour only where the weight exceeds it (approximate, faster)
depth_mode: normalized  # sum(w t) / sum(w) clipped to the samples (official); sum = the paper's plain sum(w t)
