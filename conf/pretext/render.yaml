# @package _global_
# The UniPAD objective (the default): the volume is rendered along the rays (renderer, rays groups) and the
# rendered depth / colour compared with the targets (task.loss_weights). The other options replace it with a
# competing pre-training objective on the same encoders (docs/pretexts.md):
#   python train.py pretext=occupancy | mae        (modality=lidar)
#   python train.py pretext=depth modality=camera
# Nothing to set here: task.pretext stays null.
