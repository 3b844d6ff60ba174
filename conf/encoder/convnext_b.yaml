# ConvNeXt-V1 (b) image backbone, SparK-style mask-aware.
_target_: unipad.encoders.camera_convnext.ConvNeXt
depths: [3,3,27,3]
dims: [128,256,512,1024]
drop_path_rate: 0.3
layer_scale_init: 1.0e-6
out_indices: [0, 1, 2, 3]
frozen_stages: -1
init: random            # random | file (encoder.weights = an ImageNet ConvNeXt checkpoint) | stage (encoder.weights = a pretrained.pt)
weights: null
weights_scheme: auto    # init=file key names: auto | official | timm | torchvision | spark | unipad
weights_strict: false   # init=file: refuse missing trunk keys / shape mismatches
