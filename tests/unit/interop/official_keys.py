"""Test data: the official UniPAD checkpoint's parameter names and shapes, generated from the architecture's
channel tables (the paper preset's sizes by default), filled with seeded random values.

Sizes follow the official pre-training configs: MaskSparseEncoderHD (in 5, encoder_channels
((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128)), basic blocks, conv_out 1x1x1 to 256), SECOND3D
(256 -> 128 / 256 / 512, 5 extra convs each, kernel (1, 3, 3)) + SECOND3DFPN (strides 1, 2, 4 -> 256),
MaskConvNeXt-S (depths 3, 3, 27, 3; dims 96 ... 768; norm3), CustomFPN (768 -> 256), render_conv (256 -> 32).
Sparse conv weights are in spconv 1.x layout [kz, ky, kx, C_in, C_out].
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


def camera_shapes(depths=CONVNEXT_S[0], dims=CONVNEXT_S[1], fpn_out: int = 256) -> dict[str, tuple]:
    """img_backbone.* (MaskConvNeXt, out_indices (3,), norm_out) and img_neck.* (CustomFPN, one level)."""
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
    keys |= {f"{p}norm3.weight": (dims[3],), f"{p}norm3.bias": (dims[3],)}
    return keys | {"img_neck.lateral_convs.0.conv.weight": (fpn_out, dims[3], 1, 1),
                   "img_neck.lateral_convs.0.conv.bias": (fpn_out,),
                   "img_neck.fpn_convs.0.conv.weight": (fpn_out, fpn_out, 3, 3),
                   "img_neck.fpn_convs.0.conv.bias": (fpn_out,)}


def head_shapes(camera: bool) -> dict[str, tuple]:
    """render_conv (the projection) plus a few keys of parts that have no counterpart."""
    keys = {"pts_bbox_head.render_conv.0.weight": (32, 256, 3, 3, 3), "pts_bbox_head.render_conv.0.bias": (32,),
            **_bn("pts_bbox_head.render_conv.1.", 32), "pts_bbox_head.render_model.sdf_network.0.weight": (17, 32)}
    if camera:
        keys |= {"input_proj.weight": (256, 256, 1, 1), "input_proj.bias": (256,),
                 "depth_net.reduce_conv.0.weight": (256, 256, 3, 3)}
    return keys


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
        shapes |= camera_shapes()
    return make_state(shapes | head_shapes(modality != "lidar"), seed)
