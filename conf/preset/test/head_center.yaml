# @package head
# preset=test: a tiny center head.
shared_channels: 16
head_channels: 8
bev_neck:
  out_channels: 16
