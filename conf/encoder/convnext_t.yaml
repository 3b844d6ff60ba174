# ConvNeXt-V1 (t) image backbone, SparK-style mask-aware. weights: an ImageNet-style checkpoint file (optional).
_target_: unipad.encoders.camera_convnext.ConvNeXt
depths: [3,3,9,3]
dims: [96,192,384,768]
drop_path_rate: 0.1
layer_scale_init: 1.0e-6
out_indices: [0, 1, 2, 3]
frozen_stages: -1
weights: null
weights_strict: false
