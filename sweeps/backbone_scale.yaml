# Paper Table 8: backbone scale ConvNeXt S / B / L, scratch vs UniPAD pre-trained.
#   python train.py -m --config-dir sweeps --config-name backbone_scale [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/backbone_scale_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - init_variant: unipad
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_


hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/backbone_scale_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      encoder: convnext_s,convnext_b,convnext_l
      init_variant: scratch,unipad
