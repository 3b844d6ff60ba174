# @package _global_
# The recipe of task=pretrain modality=fusion: every value of it (`python train.py task=pretrain modality=fusion`
# composes it by default). No defaults list: a file chosen by the task and modality may not override groups.
# task=pretrain, modality=fusion: RGB + depth loss, the image backbone at 0.1 x the lr (official recipe)
# when it starts from trained weights (encoder.init=file|stage, or a pretrained= hand-off), else 1 x.
# Learning rate: the short schedule of preset=cpu (160 steps: 5x the official rate; the warm-up length is the
# preset's). Official: lr 2e-4 = experiment=paper_pretrain_fusion.
recipe: {name: pretrain_fusion, schedule: short}   # what ran: checked at start (unipad/app/config_checks.py)
task:
  loss_weights:
    depth: 10.0
    rgb: 10.0
  optimizer:
    lr: 1.0e-3
  lr_mult:
    branches.camera.backbone: ${unipad.init_lr_mult:${encoder.init},${pretrained},0.1}
