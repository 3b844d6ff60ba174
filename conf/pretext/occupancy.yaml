# @package _global_
# ALSO-style occupancy (Boulch et al., CVPR 2023): query points just behind / just before / in front of the LiDAR
# returns, occupied / empty, decoded from the volume by a small MLP (unipad/pretext/occupancy.py). modality=lidar.
# Unmasked input, as ALSO (mask: null); no renderer, no rays, no render panels.
task:
  renderer: null
  rays: null
  pretext:
    _target_: unipad.pretext.occupancy.OccupancyPretext
    in_channels: ${neck.out_channels}
    width: 128                # ALSO's latent size
    queries_per_frame: ${budget.rays_per_frame}   # ALSO: 2048 per frame; here the ray budget of the render arm
    delta: 0.1                # metres around each return (ALSO)
    min_range: 1.0
    loss_weights:
      occupancy: 1.0          # BCE (ALSO: 1)
      intensity: 1.0          # L1 on intensity / 255 beside the returns (ALSO's nuScenes recipe: 1)
mask: null
callbacks:
  render_maps: null
optimized_metric: val/loss_occupancy
