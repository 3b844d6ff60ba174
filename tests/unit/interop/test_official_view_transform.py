"""Official camera view transform -> unipad's lss_aspp_official / uvtr_official: every key, the folds' known answers
(against the official DepthNet written out in plain torch), the round trip, and the refusals with their reason.

The official structure: models/detectors/uvtr_ssl.py (``input_proj``, ``depth_net`` = ``DepthNet`` or SimpleDepth)
and models/utils/uni3d_voxelpooldepth.py (``DepthNet``, ``ASPP``, ``_ASPPModule``) of Nightmare-n/UniPAD; the key
tables are ``depth_net_shapes`` / ``simple_depth_shapes`` in tests/unit/interop/official_keys.py.
"""
from __future__ import annotations

from functools import partial

import pytest
import torch
import torch.nn.functional as F

import convert
from tests.unit.interop.official_keys import (
    camera_shapes,
    depth_net_shapes,
    head_shapes,
    make_state,
    simple_depth_shapes,
)
from unipad.geometry import VolumeGrid
from unipad.interop.official import from_official, target_shapes, to_official
from unipad.view_transforms.aspp_depth import ASPPDepthNet
from unipad.view_transforms.lss import LSSViewTransform
from unipad.view_transforms.uvtr_official import UVTROfficialViewTransform

C_IN, C_OUT, ASPP_MID = 6, 8, 3  # FPN width, volume width (= the official DepthNet's mid), ASPP branch width
GRID = VolumeGrid([-4.0, -4.0, -1.0, 4.0, 4.0, 1.0], [1.0, 1.0, 1.0])


def lss(context_from: str = "input_proj") -> LSSViewTransform:
    """view_transform=lss_aspp_official at tiny sizes (4 depth bins; dropout 0 so training mode is deterministic)."""
    net = partial(ASPPDepthNet, mid_channels=C_OUT, aspp_mid_channels=ASPP_MID, dropout=0.0, context_from=context_from)
    return LSSViewTransform(GRID, C_IN, C_OUT, depth_bins=(1.0, 5.0, 1.0), depth_net=net, frustum_anchor="corner")


def official_depth_net(seed: int = 0) -> dict[str, torch.Tensor]:
    """input_proj + DepthNet of the tiny ``lss()`` in float64, conv weights scaled so activations stay O(1)."""
    sd = make_state(depth_net_shapes(C_IN, C_OUT, depth=4, aspp_mid=ASPP_MID), seed)
    return {k: (v.double() * (0.3 if v.dim() == 4 else 1.0)) if v.is_floating_point() else v for k, v in sd.items()}


def _bn(x, sd, p, training):
    # F.batch_norm updates sd's running statistics in place in training mode, as nn.BatchNorm2d
    return F.batch_norm(x, sd[p + "running_mean"], sd[p + "running_var"], sd[p + "weight"], sd[p + "bias"],
                        training, 0.1, 1e-5)


def official_forward(sd, x, training=False, pool_training=None):
    """UVTRSSL.input_proj then DepthNet.forward (reduce_conv, 3 mmdet BasicBlocks, ASPP, 1x1) on x [BN, C_IN, h, w]:
    (depth logits [BN, D, h, w], context [BN, C_OUT, h, w]). Dropout left out (p = 0). ``pool_training``: the ASPP
    pooled branch's BN mode (default: ``training``)."""
    pool_training = training if pool_training is None else pool_training
    ctx = F.conv2d(x, sd["input_proj.weight"], sd["input_proj.bias"])
    y = F.conv2d(ctx, sd["depth_net.reduce_conv.0.weight"], sd["depth_net.reduce_conv.0.bias"], padding=1)
    y = F.relu(_bn(y, sd, "depth_net.reduce_conv.1.", training))
    for i in range(3):
        q = f"depth_net.depth_conv.{i}."
        h = F.relu(_bn(F.conv2d(y, sd[q + "conv1.weight"], padding=1), sd, q + "bn1.", training))
        y = F.relu(y + _bn(F.conv2d(h, sd[q + "conv2.weight"], padding=1), sd, q + "bn2.", training))
    q = "depth_net.depth_conv.3."
    outs = [F.relu(_bn(F.conv2d(y, sd[f"{q}aspp{k}.atrous_conv.weight"], padding=0 if d == 1 else d, dilation=d),
                       sd, f"{q}aspp{k}.bn.", training)) for k, d in enumerate((1, 6, 12, 18), 1)]
    pooled = F.conv2d(F.adaptive_avg_pool2d(y, (1, 1)), sd[q + "global_avg_pool.1.weight"])
    pooled = F.relu(_bn(pooled, sd, q + "global_avg_pool.2.", pool_training))
    outs.append(F.interpolate(pooled, size=y.shape[2:], mode="bilinear", align_corners=True))
    y = F.relu(_bn(F.conv2d(torch.cat(outs, 1), sd[q + "conv1.weight"]), sd, q + "bn1.", training))
    return F.conv2d(y, sd["depth_net.depth_conv.4.weight"], sd["depth_net.depth_conv.4.bias"]), ctx


def convert_lss(state):
    vt = lss().double()
    parts, report = from_official(state, target_shapes({"view_transform": vt}), "camera")
    return vt, parts, report


def ours_forward(vt, x):
    depth, ctx = vt.predict(x[None], torch.eye(4, dtype=x.dtype).expand(1, x.shape[0], 4, 4), (64, 64))
    return depth[0], ctx[0]


def test_lss_every_key_and_the_known_answer_in_eval_and_train_mode():
    state = official_depth_net()
    vt, parts, report = convert_lss(state)
    sd = parts["view_transform"]
    assert set(sd) == set(vt.state_dict()) and not report.unfilled["view_transform"] and not report.mismatched
    assert not report.unused and not report.defaulted  # every official key copied or folded
    vt.load_state_dict(sd, strict=True)  # every shape
    assert torch.equal(sd["depth_net.depth.3.branches.2.0.weight"], state["depth_net.depth_conv.3.aspp3.atrous_conv.weight"])
    assert torch.equal(sd["depth_net.depth.1.conv1.1.running_var"], state["depth_net.depth_conv.1.bn1.running_var"])
    assert torch.equal(sd["depth_net.depth.3.fuse.0.weight"], state["depth_net.depth_conv.3.conv1.weight"])
    x = torch.randn(2, C_IN, 9, 11, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    vt.eval()
    want_depth, want_ctx = official_forward({k: v.clone() for k, v in state.items()}, x)
    depth, ctx = ours_forward(vt, x)
    torch.testing.assert_close(ctx, want_ctx, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(depth, want_depth, rtol=1e-10, atol=1e-10 * want_depth.abs().max().item())
    # training mode: the reduce conv's bias fold stays exact (the batch mean moves by the bias) and the running mean
    # keeps its offset; the pooled branch equals the official with that BN on its running statistics
    vt.train()
    ref = {k: v.clone() for k, v in state.items()}
    want_depth, _ = official_forward(ref, x, training=True, pool_training=False)
    depth, _ = ours_forward(vt, x)
    torch.testing.assert_close(depth, want_depth, rtol=1e-10, atol=1e-10 * want_depth.abs().max().item())
    mean = "depth_net.reduce.1.running_mean"
    torch.testing.assert_close(vt.state_dict()[mean], ref["depth_net.reduce_conv.1.running_mean"]
                               - state["depth_net.reduce_conv.0.bias"], rtol=1e-12, atol=1e-12)
    # (a training-mode official pooled BN uses the batch's statistics: not representable, hence "eval-mode exact")
    other, _ = official_forward({k: v.clone() for k, v in state.items()}, x, training=True, pool_training=True)
    assert not torch.allclose(other, want_depth)


def test_lss_round_trip_keeps_the_official_function():
    state = official_depth_net(seed=2)
    _, parts, _ = convert_lss(state)
    back = to_official(parts)
    assert set(back) == set(state)
    folded = {"depth_net.reduce_conv.0.bias", "depth_net.reduce_conv.1.running_mean"} | {
        k for k in state if ".global_avg_pool." in k}
    assert all(torch.equal(back[k], state[k]) for k in set(state) - folded)
    x = torch.randn(2, C_IN, 5, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    for got, want in zip(official_forward(back, x), official_forward({k: v.clone() for k, v in state.items()}, x)):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10 * want.abs().max().item())


def test_uvtr_official_takes_input_proj_and_simple_depth():
    vt = UVTROfficialViewTransform(GRID, C_IN, C_OUT, depth_bins=(0.0, 4.0, 1.0))
    state = make_state(simple_depth_shapes(C_IN, C_OUT, depth=4))
    parts, report = from_official(state, target_shapes({"view_transform": vt}), "camera")
    sd = parts["view_transform"]
    assert not report.unfilled["view_transform"] and not report.unused and not report.mismatched
    vt.load_state_dict(sd, strict=True)
    assert torch.equal(sd["level_proj.weight"], state["input_proj.weight"])
    assert torch.equal(sd["depth_net.bias"], state["depth_net.bias"])
    back = to_official(parts)
    assert set(back) == set(state) and all(torch.equal(back[k], state[k]) for k in state)


@pytest.mark.parametrize("case", ["not_official_target", "simple_depth_into_lss", "dcn", "lidar", "pool_incomplete"])
def test_what_cannot_map_stays_unused_with_its_reason(case):
    state = official_depth_net()
    vt = lss("reduce" if case == "not_official_target" else "input_proj").double()
    modality = "camera"
    if case == "simple_depth_into_lss":
        state = make_state(simple_depth_shapes(C_IN, C_OUT, depth=4))
    elif case == "dcn":
        state["depth_net.depth_conv.4.conv_offset.weight"] = torch.zeros(72, C_OUT, 3, 3)
    elif case == "lidar":
        modality = "lidar"
    elif case == "pool_incomplete":
        del state["depth_net.depth_conv.3.global_avg_pool.2.running_var"]
    parts, report = from_official(state, target_shapes({"view_transform": vt}), modality)
    if case == "pool_incomplete":  # the rest converts; the pooled branch's conv stays unfilled, its keys unused
        assert report.unfilled["view_transform"] == ["depth_net.depth.3.pool.1.bias", "depth_net.depth.3.pool.1.weight"]
        (why, keys), = report.unused.items()
        assert "ASPP pooled branch" in why and len(keys) == 5
        return
    assert "view_transform" not in parts
    (why, keys), = report.unused.items()
    assert set(keys) == set(state)
    assert {"not_official_target": "neither view_transform=lss_aspp_official nor uvtr_official",
            "simple_depth_into_lss": "depth head is SimpleDepth",
            "dcn": "use_dcn=True",
            "lidar": "not converted for modality=lidar"}[case] in why


def test_paper_abl_preset_view_transform_and_fpn_match_vs01_key_for_key():
    """uvtr_cam_vs0.1_pretrain.py (SimpleDepth, FPN 128 x 4) into experiment=paper_abl_pretrain_camera."""
    config, modules = convert.paper_preset_modules("camera", experiment="paper_abl_pretrain_camera")
    assert config["experiment"] == "paper_abl_pretrain_camera"
    targets = target_shapes({k: modules[k] for k in ("fpn", "view_transform", "projection")})
    shapes = {k: v for k, v in camera_shapes(fpn_out=128, vs01=True).items() if k.startswith("img_neck.")}
    state = make_state(shapes | simple_depth_shapes() | head_shapes(c_in=128))
    parts, report = from_official(state, targets, "camera")
    assert set(parts) == {"fpn", "view_transform", "projection"} and not report.mismatched
    assert all(not report.unfilled[p] for p in parts) and "uvtr_official" in report.summary(targets)
    for name, sd in parts.items():
        modules[name].load_state_dict(sd, strict=True, assign=True)


def test_cli_unknown_experiment_is_one_line(tmp_path, capsys):
    src = tmp_path / "official.pth"
    torch.save({"state_dict": {"input_proj.bias": torch.zeros(2)}}, src)
    assert convert.main(["from-official", str(src), str(tmp_path / "o.pt"), "--experiment", "paper_nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [("error: --experiment=paper_nope: no conf/experiment/paper_nope.yaml; expected an experiment name, "
                    "e.g. paper_pretrain_fusion (vs0.075) or paper_abl_pretrain_camera (vs0.1)")], err


def test_cli_refuses_the_other_pipelines_checkpoint_naming_its_experiment(tmp_path, monkeypatch, capsys):
    """A vs0.1 (SimpleDepth) checkpoint into the vs0.075 lift: one line naming --experiment, nothing written."""
    encoder = torch.nn.Module()
    encoder.stem = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 4, stride=4))  # = official downsample_layers.0.0
    modules = {"camera_encoder": encoder, "view_transform": lss()}
    monkeypatch.setattr(convert, "paper_preset_modules", lambda modality, experiment=None: ({}, modules))
    state = make_state(simple_depth_shapes(C_IN, C_OUT, depth=4)
                       | {"img_backbone.downsample_layers.0.0.weight": (4, 3, 4, 4)})
    src, out = tmp_path / "official.pth", tmp_path / "pretrained.pt"
    torch.save({"state_dict": state}, src)
    assert convert.main(["from-official", str(src), str(out), "--modality", "camera"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [(f"error: {src}: part 'view_transform' not converted: the checkpoint's depth head is SimpleDepth, "
                    "the target's view_transform=lss_aspp_official holds a DepthNet (a vs0.1 checkpoint: convert it "
                    "with --experiment paper_abl_pretrain_camera); --allow-partial writes the other parts")], err
    assert not out.exists()
