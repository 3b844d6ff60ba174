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
  lr: ???            # the experiment's (conf/experiment/<task>_<modality>.yaml)
  weight_decay: 0.01
scheduler: ${scheduler}   # the scheduler group
loss_weights:
  depth: ???           # the experiment's
  rgb: ???
  depth_net: 0.0       # BEVDepth-style depth supervision of the view transform (off in pre-training)
seed: ${seed}
lr_mult: {}            # lr multiplier per parameter-name prefix
evaluator:             # render metrics of validation: depth L1 / abs-rel (all, masked, visible rays), RGB PSNR
  _target_: unipad.eval.render_evaluator.RenderEvaluator
pretext: null          # another objective in place of rendering: set by the pretext group (conf/pretext/)
