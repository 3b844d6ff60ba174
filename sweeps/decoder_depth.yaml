# Paper ablation: decoder depth (D_SDF, D_RGB) in (2,2), (4,3), (5,4), (6,4), (7,5). Run:
#   python train.py -m --config-dir sweeps --config-name decoder_depth [preset=test]
# Each pair is one option of the conf/decoder_depth group, so the pairs are swept together.
defaults:
  - train
  - _self_

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/decoder_depth_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      decoder_depth: sdf2_rgb2,sdf4_rgb3,sdf5_rgb4,sdf6_rgb4,sdf7_rgb5
