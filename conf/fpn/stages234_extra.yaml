# The official vs0.1 camera neck (img_neck of uvtr_cam_vs0.1_pretrain.py / abl_uvtr_cam_vs0.1_finetune.py): the
# top-down FPN over stages 2-4 (start_level 1 of the backbone's 4 outputs) at 128 channels, plus a fourth level by a
# 3x3 stride-2 conv on the last output (mmdet add_extra_convs="on_output"): strides 8, 16, 32, 64. The UVTR lift
# (view_transform=uvtr_official) samples all four. The ablation experiments' neck (experiment=paper_abl_*).
_target_: unipad.encoders.fpn_extra_convs.FPNExtraConvs
in_channels: ${encoder.dims}
out_channels: 128
num_outs: 4
start_level: 1
relu_before_extra_convs: true
