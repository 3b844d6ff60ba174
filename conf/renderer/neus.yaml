# NeuS volume rendering of an SDF field (paper defaults: 72 + 24 samples; the field: conf/field/sdf.yaml).
defaults:
  - /field@field: sdf   # renderer.field: the SDF field (conf/field/sdf.yaml)
  - _self_
_target_: unipad.renderers.neus.NeuSRenderer
n_samples: 72
n_importance: 24
up_sample_steps: 1
base_variance: 64.0
near: 1.0
init_variance: 0.3
alpha: sdf_diff     # the paper's consecutive-sample formula (no normals needed); "cos" = official NeuS estimator
cos_at: mid         # alpha=cos: field (SDF, gradient, colour) at interval midpoints; start = at the starts (official)
depth_at: mid       # depth from interval midpoints; start = from the starts (official DepthRenderer)
depth_clip: ray     # normalized depth clipped to the ray's samples; frame = to all samples of the frame's rays (official)
single_jitter: true # one stratified jitter per ray (official) instead of one per sample
rgb_min_weight: 0.0 # > 0: evaluate colour only where the weight exceeds it (approximate, faster)
depth_mode: normalized  # sum(w t) / sum(w) clipped to the samples (official); sum = the paper's plain sum(w t)
