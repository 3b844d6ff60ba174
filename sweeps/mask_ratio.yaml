# Paper Table 9: image-patch mask ratio (camera).
#   python train.py -m --config-dir sweeps --config-name mask_ratio [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/mask_ratio_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_

finetune: [experiment=paper_abl_detection_camera]   # abl_uvtr_cam_vs0.1_finetune.py: 12 epochs on 50 %

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/mask_ratio_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      mask.ratio: 0.1,0.3,0.5,0.7,0.9
