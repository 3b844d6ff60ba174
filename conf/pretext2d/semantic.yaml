# Supervised stand-in: per-pixel classes of the synthetic cameras (0 = sky + the 16 lidarseg classes), an FPN-style
# head, cross-entropy. Stands in for the supervised ImageNet-1k ConvNeXt the official scratch baseline starts from.
_target_: unipad.heads.image_pretext.SemanticPretext
in_channels: ${encoder.dims}
num_classes: 17
width: 64
