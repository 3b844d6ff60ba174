# Masked volumetric-rendering pre-training. Modality files add the branches and the recipe.
_target_: unipad.tasks.pretrain.PretrainTask
grid: ${grid}
branches: {}
projection: ${neck}
renderer: ${renderer}
sampler: ${sampler}
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 2.0e-5
  weight_decay: 0.01
scheduler:
  _target_: unipad.tasks.schedules.one_cycle
  _partial_: true
  max_lr: 2.0e-4
  pct_start: 0.4
  div_factor: 10.0
  final_div_factor: 1.0e4
loss_weights:
  depth: 10.0
  rgb: 0.0
seed: ${seed}
