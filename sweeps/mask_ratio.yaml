# Paper Table: point-mask ratio ablation (LiDAR). Run:
#   python train.py -m --config-dir sweeps --config-name mask_ratio [preset=test]
# then: python sweeps/collate.py outputs/multirun/mask_ratio_<time> --metric val/depth_l1_masked
defaults:
  - train
  - _self_

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/mask_ratio_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      mask.ratio: 0.1,0.3,0.5,0.7,0.8,0.9
