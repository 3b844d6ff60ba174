# 2D pre-training of the camera backbone on the synthetic image pool (data=image_pool): the in-project stand-ins
# for the ImageNet ConvNeXt files the official pipeline starts from. The pretext is the pretext2d group
# (spark: masked image modelling, the UniPAD pre-training's init; semantic: supervised, the scratch baseline's;
# mono3d: FCOS3D-style monocular 3D detection, Table 3's FCOS3D init). Run it through experiment=pretrain2d_spark |
# pretrain2d_semantic | pretrain2d_mono3d (they pick the data and the pretext; mono3d also its task subclass).
# The export's camera_encoder part is loaded by encoder.init=stage encoder.weights=RUN/pretrained.pt.
_target_: unipad.tasks.pretrain2d.ImagePretrainTask
backbone: ${encoder}
pretext: ${pretext2d}
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: ???            # the experiment's (conf/experiment/pretrain2d_camera.yaml)
  weight_decay: 0.05
scheduler: ${scheduler}
seed: ${seed}
lr_mult: {}
