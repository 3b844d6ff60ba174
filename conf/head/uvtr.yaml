# The paper's downstream detector: UVTR's query head on the fine-tune volume (unipad/heads/uvtr_head.py).
# Learned queries with 3D reference points, decoder layers (self-attention -> norm -> one trilinear sample of
# the volume per query -> norm -> FFN -> norm), box refinement, Hungarian matching, focal + L1 + IoU losses,
# denoising queries, no NMS. The values are the official fine-tune configs' (UVTRDNHead); the CPU and test
# presets shrink the widths (conf/preset/<preset>/head_uvtr.yaml).
#   python train.py task=detection head=uvtr
_target_: unipad.heads.uvtr_head.UVTRHead
volume_channels: ${neck.out_channels}
pc_range: ${grid.pc_range}
assigner:
  _target_: unipad.boxes.hungarian.HungarianAssigner
  cls_weight: 2.0            # focal cost
  reg_weight: 0.25           # weighted L1 cost (centre, log sizes, yaw; not velocity)
  code_weights: ${..code_weights}
  reg_dims: 8
  alpha: 0.25
  gamma: 2.0
embed_dims: 256
num_queries: 900
num_layers: 6
num_heads: 8
ffn_channels: 512
dropout: 0.1
attn_dropout: null         # on the self-attention weights; null = dropout (official)
num_reg_fcs: 2
code_weights: [2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]   # cx cy log-lw cz log-h sin cos vx vy
loss_weights: {cls: 2.0, bbox: 0.25, iou: 0.5}   # focal (weight 2), L1 (0.25), IoU L1 (the DN head's 0.5)
focal_alpha: 0.25
focal_gamma: 2.0
dn_groups: 10              # denoising copies of the ground truth (0 = off)
dn_noise_scale: 1.0        # centre jitter in half box sizes
dn_split: 0.75             # jitter norm above this: the copy must predict background
dn_weight: 1.0
iou_score_power: 0.5       # score = class^0.5 x predicted IoU^0.5 (official NMSFreeIoUCoder)
max_boxes: 300
score_threshold: 0.0
post_center_range: [-61.2, -61.2, -10.0, 61.2, 61.2, 10.0]
