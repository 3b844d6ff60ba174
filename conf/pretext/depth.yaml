# @package _global_
# DD3D-style dense depth (Park et al., ICCV 2021): a depth head on every FPN level of the camera branch, L1 against
# the projected LiDAR depth, no labels (unipad/pretext/depth.py). modality=camera. Unmasked images, as DD3D
# (mask: null); no renderer, no rays, no render panels. The view transform gets no gradient.
task:
  renderer: null
  rays: null
  pretext:
    _target_: unipad.pretext.depth.ImageDepthPretext
    in_channels: ${oc.select:fpn.out_channels,null}   # null without a camera branch: refused at start
    width: 64
    init_depth: 10.0          # metres the head starts at
    loss_weights:
      depth: 10.0             # L1 in the normalised frame (metres x grid.scene_scale), the render arm's weight
mask: null
callbacks:
  render_maps: null
optimized_metric: val/loss_depth
