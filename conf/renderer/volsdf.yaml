# VolSDF volume rendering of an SDF field: Laplace density sigma = Psi_beta(-sdf) / beta, learnable beta.
# S = n_samples + n_importance intervals per ray (the preset sets both, as for NeuS).
defaults:
  - /field@field: sdf   # renderer.field: the SDF field (conf/field/sdf.yaml)
  - _self_
_target_: unipad.renderers.volsdf.VolSDFRenderer
n_samples: 72           # stratified intervals over [near, box exit]
n_importance: 24        # edges added by the sampler near the surface
near: 1.0               # metres
init_beta: 0.1          # VolSDF init; normalised units (metres * grid.scene_scale: 0.1 = 5.4 m at the paper grid)
beta_min: 1.0e-4        # beta = beta_min + |b|
sampling: error_bound   # VolSDF error-bounded sampler; "uniform_importance" = one bisection, no upsampling rounds
n_eval_samples: 32      # samples added per error-bound upsampling round (no gradient)
eps: 0.1                # opacity error bound of the sampler
upsample_iters: 3       # upsampling rounds (error_bound only)
beta_iters: 10          # bisection steps for the per-ray sampling beta
single_jitter: true     # one stratified jitter per ray instead of one per sample
depth_mode: normalized  # sum(w t) / sum(w) clipped to the samples (official); sum = the paper's plain sum(w t)
