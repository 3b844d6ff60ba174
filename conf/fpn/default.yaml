# FPN on the backbone's 4 stages (lateral 1x1 + top-down + 3x3); the view transform picks its levels.
_target_: unipad.encoders.fpn.FPN
in_channels: ${encoder.dims}
out_channels: 128
num_outs: 4
start_level: 0
