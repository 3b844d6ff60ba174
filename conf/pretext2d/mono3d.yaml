# FCOS3D-style monocular 3D detection (Wang et al., ICCVW 2021): the supervised init a monocular 3D detector gives
# the camera backbone (the paper's Table 3 FCOS3D row). A dense head on the backbone's levels fused at stride 8:
# focal-loss class map, centerness, 2D offset to the projected 3D centre, log depth, log size, yaw (sin, cos); the
# targets are the frame's 3D boxes projected into each camera (docs/pretexts.md). Needs the boxes in the batch: run
# it as experiment=pretrain2d_mono3d (its task and data read them).
_target_: unipad.heads.mono3d_pretext.Mono3DPretext
in_channels: ${encoder.dims}
num_classes: 10        # DETECTION_CLASSES
width: 64
tower_convs: 2         # FCOS3D: 4
level: 1               # the head's backbone level (1 = stride 8)
radius: 1.5            # FCOS3D's center-sampling radius, in strides
centerness_alpha: 2.5  # FCOS3D's
min_depth: 0.5         # m: nearer centres are not targets
code_weights: null     # 8 L1 weights (offset x/y, log depth, log l/w/h, sin/cos yaw); null = 1
loss_weights: null     # per term (cls, centerness, offset, log_depth, log_size, yaw); null = 1
