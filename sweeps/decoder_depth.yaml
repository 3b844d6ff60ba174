# Paper Table 10: decoder depth (D_SDF, D_RGB); each pair is one option of the conf/decoder_depth group.
#   python train.py -m --config-dir sweeps --config-name decoder_depth [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/decoder_depth_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_

finetune: [experiment=paper_abl_detection_camera]   # abl_uvtr_cam_vs0.1_finetune.py: 12 epochs on 50 %

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/decoder_depth_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      decoder_depth: sdf2_rgb2,sdf4_rgb3,sdf5_rgb4,sdf6_rgb4,sdf7_rgb5
