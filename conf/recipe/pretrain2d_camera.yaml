# @package _global_
# task=pretrain2d, modality=camera: the 2D stage on the image pool (SparK by default; experiment=pretrain2d_semantic
# for the supervised stand-in). All four backbone levels feed the pretext head; no render panels; the export is
# pretrained.pt (camera_encoder). Schedule: conf/experiment/pretrain2d_*.yaml.
recipe: {name: pretrain2d_camera, schedule: short}
encoder:
  out_indices: [0, 1, 2, 3]
callbacks:
  render_maps: null
optimized_metric: val/loss
