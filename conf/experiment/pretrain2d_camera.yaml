# @package _global_
# The recipe of task=pretrain2d modality=camera: every value of it (`python train.py task=pretrain2d modality=camera`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=pretrain2d, modality=camera: the 2D stage on the image pool (run it as experiment=pretrain2d_spark | pretrain2d_semantic,
# which add the data and the pretext). All four backbone levels feed the pretext head; no render panels; the export is
# pretrained.pt (camera_encoder).
recipe: {name: pretrain2d_camera, schedule: short}
encoder:
  out_indices: [0, 1, 2, 3]
callbacks:
  render_maps: null
optimized_metric: val/loss
task:
  optimizer:
    lr: 1.0e-3
trainer:
  max_epochs: 6
