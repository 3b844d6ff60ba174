# Paper Table 12: rendering technique (NeuS / VolSDF / UniSurf), plus 3D Gaussian splatting (renderer=gaussian).
#   python train.py -m --config-dir sweeps --config-name renderer [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/renderer_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - override /modality: camera
  - _self_

finetune: [task=detection, data.label_fraction=0.5]   # the paper: 12 epochs on 50 % of the image data

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/renderer_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      renderer: neus,volsdf,unisurf,gaussian
