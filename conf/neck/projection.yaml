# Projection layer on the unified volume: L x (Conv3d k3 + BN + ReLU) to 32 channels.
_target_: unipad.necks.projection.VolumeProjection
in_channels: ${encoder.out_channels}
out_channels: 32
num_layers: 1
kernel_size: 3
