"""Test data: the official UniPAD checkpoint's parameter names and shapes, generated from the architecture's
channel tables (the paper preset's sizes by default), filled with seeded random values.

Sizes follow the official pre-training configs: MaskSparseEncoderHD (in 5, encoder_channels
((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128)), basic blocks, conv_out 1x1x1 to 256), SECOND3D
(256 -> 128 / 256 / 512, 5 extra convs each, kernel (1, 3, 3)) + SECOND3DFPN (strides 1, 2, 4 -> 256),
MaskConvNeXt-S (depths 3, 3, 27, 3; dims 96 ... 768; norm3), CustomFPN (768 -> 256), render_conv (256 -> 32).
Sparse conv weights are in spconv 1.x layout [kz, ky, kx, C_in, C_out]. The camera view transform follows
models/detectors/uvtr_ssl.py (``input_proj``, ``depth_net``) and models/utils/uni3d_voxelpooldepth.py (``DepthNet``,
``ASPP``, ``_ASPPModule``, with mmdet's ResNet ``BasicBlock``) of Nightmare-n/UniPAD.
"""
from __future__ import annotations

import torch

LIDAR_STAGES = ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128))
CONVNEXT_S = ((3, 3, 27, 3), (96, 192, 384, 768))


def _bn(prefix: str, c: int, nbt: bool = True) -> dict[str, tuple]:
    out = {f"{prefix}weight": (c,), f"{prefix}bias": (c,), f"{prefix}running_mean": (c,), f"{prefix}running_var": (c,)}
    if nbt:
        out[f"{prefix}num_batches_tracked"] = ()
    return out


def lidar_shapes(in_channels: int = 5, stages=LIDAR_STAGES, out_channels: int = 256) -> dict[str, tuple]:
    """pts_middle_encoder.* of MaskSparseEncoderHD with block_type='basicblock'."""
    p = "pts_middle_encoder."
    c = stages[0][0]
    keys = {f"{p}conv_input.0.weight": (3, 3, 3, in_channels, c), **_bn(f"{p}conv_input.1.", c)}
    for i, stage in enumerate(stages, 1):
        for j, c_out in enumerate(stage):
            q = f"{p}encoder_layers.encoder_layer{i}.{j}."
            if j == len(stage) - 1 and i < len(stages):  # the strided conv closing the stage
                keys |= {f"{q}0.weight": (3, 3, 3, c, c_out), **_bn(f"{q}1.", c_out)}
            else:
                keys |= {f"{q}conv1.weight": (3, 3, 3, c, c), **_bn(f"{q}bn1.", c),
                         f"{q}conv2.weight": (3, 3, 3, c, c), **_bn(f"{q}bn2.", c)}
            c = c_out
    return keys | {f"{p}conv_out.0.weight": (1, 1, 1, c, out_channels), **_bn(f"{p}conv_out.1.", out_channels)}


def dense_shapes(c_in: int = 256, channels=(128, 256, 512), layers=(5, 5, 5), strides=(1, 2, 4), out: int = 256):
    """pts_backbone.* (SECOND3D, not cascaded) and pts_neck.* (SECOND3DFPN, conv for stride 1)."""
    keys: dict[str, tuple] = {}
    for i, (c, n) in enumerate(zip(channels, layers)):
        for k in range(n + 1):
            keys |= {f"pts_backbone.blocks.{i}.{3 * k}.weight": (c, c_in if k == 0 else c, 1, 3, 3),
                     **_bn(f"pts_backbone.blocks.{i}.{3 * k + 1}.", c)}
    for i, (c, s) in enumerate(zip(channels, strides)):
        w = (out, c, 1, 1, 1) if s == 1 else (c, out, 1, s, s)  # Conv3d vs ConvTranspose3d
        keys |= {f"pts_neck.deblocks.{i}.0.weight": w, **_bn(f"pts_neck.deblocks.{i}.1.", out)}
    return keys


def camera_shapes(depths=CONVNEXT_S[0], dims=CONVNEXT_S[1], fpn_out: int = 256, vs01: bool = False) -> dict[str, tuple]:
    """img_backbone.* (MaskConvNeXt, norm_out) and img_neck.*: vs0.075 = out_indices (3,) + CustomFPN (one level);
    vs01 = out_indices (0, 1, 2, 3) + mmdet FPN (start_level 1, add_extra_convs on_output: a 4th fpn_conv)."""
    p = "img_backbone."
    keys = {f"{p}downsample_layers.0.0.weight": (dims[0], 3, 4, 4), f"{p}downsample_layers.0.0.bias": (dims[0],),
            f"{p}downsample_layers.0.1.weight": (dims[0],), f"{p}downsample_layers.0.1.bias": (dims[0],)}
    for i in range(1, 4):
        q = f"{p}downsample_layers.{i}."
        keys |= {f"{q}0.weight": (dims[i - 1],), f"{q}0.bias": (dims[i - 1],),
                 f"{q}1.weight": (dims[i], dims[i - 1], 2, 2), f"{q}1.bias": (dims[i],)}
    for i, (n, c) in enumerate(zip(depths, dims)):
        for j in range(n):
            q = f"{p}stages.{i}.{j}."
            keys |= {f"{q}dwconv.weight": (c, 1, 7, 7), f"{q}dwconv.bias": (c,), f"{q}norm.weight": (c,),
                     f"{q}norm.bias": (c,), f"{q}pwconv1.weight": (4 * c, c), f"{q}pwconv1.bias": (4 * c,),
                     f"{q}pwconv2.weight": (c, 4 * c), f"{q}pwconv2.bias": (c,), f"{q}gamma": (c,)}
    for i in range(4) if vs01 else (3,):
        keys |= {f"{p}norm{i}.weight": (dims[i],), f"{p}norm{i}.bias": (dims[i],)}
    lateral_in = dims[1:] if vs01 else dims[3:]
    for i, c in enumerate(lateral_in):
        keys |= {f"img_neck.lateral_convs.{i}.conv.weight": (fpn_out, c, 1, 1),
                 f"img_neck.lateral_convs.{i}.conv.bias": (fpn_out,)}
    for i in range(len(lateral_in) + (1 if vs01 else 0)):
        keys |= {f"img_neck.fpn_convs.{i}.conv.weight": (fpn_out, fpn_out, 3, 3),
                 f"img_neck.fpn_convs.{i}.conv.bias": (fpn_out,)}
    return keys


def depth_net_shapes(c_in: int = 256, c_out: int = 256, depth: int = 118, aspp_mid: int = 96) -> dict[str, tuple]:
    """vs0.075: UVTRSSL.input_proj (mmcv Conv2d 1x1 with bias, FPN width -> c_out) and
    ``DepthNet(c_out, c_out, depth, use_dcn=False, aspp_mid_channels=aspp_mid)``: reduce_conv (Conv2d 3x3 with
    bias, BN), depth_conv = 3 BasicBlocks (conv1/bn1/conv2/bn2, no biases), ASPP (aspp1 1x1, aspp2..4 3x3 dilated,
    each atrous_conv + bn; global_avg_pool = pool, conv 1x1 without bias, BN; conv1 1x1 over the 5 branches + bn1),
    the 1x1 depth conv (with bias)."""
    mid = c_out
    keys = {"input_proj.weight": (c_out, c_in, 1, 1), "input_proj.bias": (c_out,),
            "depth_net.reduce_conv.0.weight": (mid, c_out, 3, 3), "depth_net.reduce_conv.0.bias": (mid,),
            **_bn("depth_net.reduce_conv.1.", mid)}
    for i in range(3):
        q = f"depth_net.depth_conv.{i}."
        keys |= {f"{q}conv1.weight": (mid, mid, 3, 3), **_bn(f"{q}bn1.", mid),
                 f"{q}conv2.weight": (mid, mid, 3, 3), **_bn(f"{q}bn2.", mid)}
    q = "depth_net.depth_conv.3."
    for k in range(1, 5):
        keys |= {f"{q}aspp{k}.atrous_conv.weight": (aspp_mid, mid, *((1, 1) if k == 1 else (3, 3))),
                 **_bn(f"{q}aspp{k}.bn.", aspp_mid)}
    return keys | {f"{q}global_avg_pool.1.weight": (aspp_mid, mid, 1, 1), **_bn(f"{q}global_avg_pool.2.", aspp_mid),
                   f"{q}conv1.weight": (mid, 5 * aspp_mid, 1, 1), **_bn(f"{q}bn1.", mid),
                   "depth_net.depth_conv.4.weight": (depth, mid, 1, 1), "depth_net.depth_conv.4.bias": (depth,)}


def simple_depth_shapes(c_in: int = 128, c_out: int = 128, depth: int = 64) -> dict[str, tuple]:
    """vs0.1: UVTRSSL.input_proj (1x1, shared by the FPN levels) and SimpleDepth = ``Conv2d(c_out, depth, 1)``."""
    return {"input_proj.weight": (c_out, c_in, 1, 1), "input_proj.bias": (c_out,),
            "depth_net.weight": (depth, c_out, 1, 1), "depth_net.bias": (depth,)}


def head_shapes(c_in: int = 256) -> dict[str, tuple]:
    """render_conv (the projection; c_in = RenderHead in_channels) plus a key of a part that has no counterpart."""
    return {"pts_bbox_head.render_conv.0.weight": (32, c_in, 3, 3, 3), "pts_bbox_head.render_conv.0.bias": (32,),
            **_bn("pts_bbox_head.render_conv.1.", 32), "pts_bbox_head.render_model.sdf_network.0.weight": (17, 32)}


def make_state(shapes: dict[str, tuple], seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, s in shapes.items():
        if k.endswith("num_batches_tracked"):
            out[k] = torch.randint(0, 1000, (), generator=g)
        elif k.endswith("running_var"):
            out[k] = torch.rand(s, generator=g) + 0.5
        else:
            out[k] = torch.randn(s, generator=g)
    return out


def official_state(modality: str, seed: int = 0) -> dict[str, torch.Tensor]:
    shapes: dict[str, tuple] = {}
    if modality in ("lidar", "fusion"):
        shapes |= lidar_shapes() | dense_shapes()
    if modality in ("camera", "fusion"):
        shapes |= camera_shapes() | depth_net_shapes()
    return make_state(shapes | head_shapes(), seed)


def official_abl_camera_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """uvtr_cam_vs0.1_pretrain.py: MaskConvNeXt-S (4 output norms), FPN 128 x 4, input_proj + SimpleDepth."""
    return make_state(camera_shapes(fpn_out=128, vs01=True) | simple_depth_shapes() | head_shapes(c_in=128), seed)
