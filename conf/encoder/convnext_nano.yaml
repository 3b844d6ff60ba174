# ConvNeXt-V1 (nano, a CPU variant) image backbone, SparK-style mask-aware. weights: an ImageNet-style checkpoint file (optional).
_target_: unipad.encoders.camera_convnext.ConvNeXt
depths: [1,1,2,1]
dims: [16,32,64,128]
drop_path_rate: 0.0
layer_scale_init: 1.0e-6
out_indices: [0, 1, 2, 3]
frozen_stages: -1
weights: null
weights_strict: false
