# Paper Table 13: ray sampling strategy: dilation (I = 16), random (K = 512 per view), depth-aware.
#   python train.py -m --config-dir sweeps --config-name rays [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/rays_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_

finetune: [experiment=paper_abl_detection_camera]   # abl_uvtr_cam_vs0.1_finetune.py: 12 epochs on 50 %
budget:
  rays_per_view: 512

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/rays_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      rays: dilation,random,depth_aware_rgb_abl
