# Paper Table 14: feature projection: with, without in pre-training, without in fine-tuning, shared.
#   python train.py -m --config-dir sweeps --config-name projection [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/projection_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - projection_variant: with
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_


hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/projection_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      projection_variant: with,without_pretrain,without_finetune,shared
