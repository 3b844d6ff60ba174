# ConvNeXt-V1 (pico, for tests) image backbone, SparK-style mask-aware. weights: an ImageNet-style checkpoint file (optional).
_target_: unipad.encoders.camera_convnext.ConvNeXt
depths: [1,1,1,1]
dims: [8,16,32,64]
drop_path_rate: 0.0
layer_scale_init: 1.0e-6
out_indices: [0, 1, 2, 3]
frozen_stages: -1
weights: null
weights_strict: false
