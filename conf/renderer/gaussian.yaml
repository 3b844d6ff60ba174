# 3D Gaussian splatting at the sampled pixels: Gaussians predicted at anchors along each ray, their 2D footprints
# composited front to back in depth order. K = n_samples + n_importance anchors per ray, all stratified (the
# preset's sample budget, like for like with NeuS). The field: conf/field/gaussian.yaml.
defaults:
  - /field@field: gaussian   # renderer.field: the Gaussian field
  - _self_
_target_: unipad.renderers.gaussian.GaussianRenderer
n_samples: 72
n_importance: 24
near: 1.0               # metres
eps2d: 1.0e-6           # footprint dilation, rad^2 (3D Gaussian splatting's low-pass filter; 0.3 px^2 at f = 550 px)
single_jitter: true     # one stratified jitter per ray instead of one per anchor
depth_mode: normalized  # sum(w z) / sum(w) over the Gaussians' depths (gsplat's expected depth); sum = plain sum(w z)
backend: torch          # torch (any device) | gsplat (CUDA rasteriser, one 1x1 camera per ray) | auto
recompute: splat       # recomputed in backward instead of kept: splat (the projection) | all (+ lookup and MLP: least memory)
