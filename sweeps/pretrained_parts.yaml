# Paper Table 16: pre-trained components loaded into the detector: encoder, + FPN, + view transform.
#   python train.py -m --config-dir sweeps --config-name pretrained_parts [encoder=convnext_nano on CPU] [seed=0,1,2]
#   python sweeps/collate.py outputs/multirun/pretrained_parts_<time> --stage finetune --metric val/NDS
# Downstream NDS comes from the devkit, so the data must be nuScenes-format: data=nuscenes data.root=... or the
# exported synthetic world (data=synthetic_nuscenes). Pre-training metrics: collate without --stage.
defaults:
  - train
  - parts_variant: encoder
  - override /experiment: paper_abl_pretrain_camera   # the vs0.1 ablation pipeline the paper's tables ran on
  - _self_


hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/pretrained_parts_${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      parts_variant: encoder,encoder_fpn,encoder_fpn_vt
