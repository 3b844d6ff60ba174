# @package _global_
# GD-MAE / Voxel-MAE-style masked point reconstruction: the LiDAR block mask (mask group, as the render arm), every
# masked voxel's points predicted from its volume feature and scored by Chamfer distance, plus the occupancy of the
# voxels the encoder did not see (unipad/pretext/mae.py). modality=lidar. No renderer, no rays, no render panels.
task:
  renderer: null
  rays: null
  pretext:
    _target_: unipad.pretext.mae.MaskedPointPretext
    in_channels: ${neck.out_channels}
    width: 128
    points_per_voxel: 16      # K predicted points per masked voxel
    max_target_points: 32     # at most this many true points per voxel (random subset)
    loss_weights:
      chamfer: 1.0            # L2 Chamfer in voxel units (GD-MAE)
      occupancy: 1.0          # masked / empty voxel occupancy, balanced BCE (Voxel-MAE); 0 = Chamfer alone
callbacks:
  render_maps: null
optimized_metric: val/loss_chamfer
