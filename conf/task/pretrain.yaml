# Masked volumetric-rendering pre-training. Modality files add the branches and the recipe.
_target_: unipad.tasks.pretrain.PretrainTask
grid: ${grid}
branches: ${branches}    # set by the modality group
projection: ${neck}
fuser: ${oc.select:fuser,null}   # modality=fusion sets the fuser group; null = sum
renderer: ${renderer}
rays: ${rays}
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 2.0e-5
  weight_decay: 0.01
scheduler: ${scheduler}   # the scheduler group
loss_weights:
  depth: 10.0
  rgb: 0.0
  depth_net: 0.0       # BEVDepth-style depth supervision of the view transform (off in pre-training)
seed: ${seed}
lr_mult: {}            # lr multiplier per parameter-name prefix
pretext: null          # another objective in place of rendering: set by the pretext group (conf/pretext/)
