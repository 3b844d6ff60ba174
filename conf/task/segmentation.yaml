# LiDAR semantic segmentation fine-tuning: a sparse U-Net whose down path is the pre-training
# LiDAR encoder (part `lidar_encoder`), a per-point head over the 16 nuScenes lidarseg classes.
#   python train.py task=segmentation pretrained=PATH/pretrained.pt    (pretrained=null: from scratch)
_target_: unipad.tasks.segmentation.SegmentationTask
branches: ${branches}            # the modality's branches; only `lidar` is used (its mask must be null)
num_classes: 16
unet:                            # the sparse U-Net, given the LiDAR branch's encoder as its down path
  _target_: unipad.encoders.spunet.SparseUNet
  _partial_: true
  decoder_channels: null         # per encoder level 0..L-2 (fine to coarse); null = the encoder's channels
  decoder_blocks: 1              # residual SubM blocks per decoder stage
head:                            # the per-point classifier, given the U-Net's output channels and the class count
  _target_: unipad.heads.segmentation.PointSegHead
  _partial_: true
  hidden_channels: null          # width of one hidden Linear-BN-ReLU layer; null = one linear layer
  dropout: 0.0                   # dropout before the classifier
bn_momentum: 0.1                 # every BN of the U-Net (the encoder's own 0.01 lags in short fine-tunes); null = keep
loss_weights:
  ce: 1.0
  lovasz: 1.0                    # Lovász-softmax (IoU surrogate); 0 = cross-entropy only
class_weighting: null            # null | inverse_sqrt_frequency (CE weights from the training labels)
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: ???            # the experiment's (conf/experiment/<task>_<modality>.yaml)
  weight_decay: 0.01
scheduler: ${scheduler}          # the scheduler group (one-cycle for modality=lidar)
lr_mult: {}                      # lr multiplier per parameter-name prefix, e.g. {unet.encoder: 0.1}
pretrained: ${pretrained}
pretrained_parts: ${pretrained_parts}
pretrained_strict: ${pretrained_strict}
evaluator:                       # scores validation: confusion-matrix mIoU always, LidarSegEval on nuScenes-format data
  _target_: unipad.eval.segmentation_evaluator.SegmentationEvaluator
  results_dir: ${paths.run_dir}/lidarseg_results   # devkit-format predictions (nuScenes-format data only)
  devkit_eval: true              # score nuScenes-format validation data with nuscenes-devkit's LidarSegEval
seed: ${seed}
pictures:                        # <run>/segmentation/seg_*.png: validation frame 0, prediction | ground truth | errors
  seg:
    _target_: unipad.callbacks.pictures.SegmentationPicture
    every_n_epochs: 1            # 0 = never (the last epoch always draws)
