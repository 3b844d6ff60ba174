# @package _global_
# No dense 3D stage: the sparse encoder's volume goes to the projection as is (ablation). Presets may still
# leave dense3d sizes in the config; nothing reads them.
branches:
  lidar:
    dense: null
neck:
  in_channels: ${encoder.out_channels}
