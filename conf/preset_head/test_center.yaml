# @package _global_
# preset=test: a tiny center head.
head:
  shared_channels: 16
  head_channels: 8
  bev_neck:
    out_channels: 16
