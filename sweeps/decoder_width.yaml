# Paper Table 11: decoder width (SDF and RGB MLPs share the swept width).
#   python train.py -m --config-dir sweeps --config-name decoder_width [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/decoder_width_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - override /modality: camera
  - _self_

finetune: [task=detection, data.label_fraction=0.5]   # the paper: 12 epochs on 50 % of the image data
renderer:
  field:
    rgb_width: ${renderer.field.sdf_width}

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/decoder_width_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      renderer.field.sdf_width: 16,32,64,128,256
