# UniSurf volume rendering: the field's scalar output is an occupancy logit, alpha = sigmoid(logit) per sample.
# S = n_samples + n_importance points per ray (the preset sets both, as for NeuS).
defaults:
  - /field@field: sdf   # renderer.field: the SDF field (conf/field/sdf.yaml)
  - _self_
_target_: unipad.renderers.unisurf.UniSurfRenderer
n_samples: 72           # uniform points over [near, box exit]
n_importance: 24        # points in [t_s - delta, t_s + delta] around the first surface crossing t_s
n_march: 0              # 0 = find the crossing on the uniform points; > 0 = on that many extra no-gradient points
n_secant: 8             # regula-falsi steps refining the crossing
near: 1.0               # metres
# interval half-width delta_k = max(delta_max * exp(-k * delta_decay), delta_min), normalised units
# (metres * grid.scene_scale), k = training steps (the renderer's `steps_seen` buffer, saved in checkpoints)
delta_max: 1.0
delta_min: 0.05
delta_decay: 1.5e-5
single_jitter: true     # one stratified jitter per ray instead of one per sample
depth_mode: normalized  # sum(w t) / sum(w) clipped to the samples (official); sum = the paper's plain sum(w t)
