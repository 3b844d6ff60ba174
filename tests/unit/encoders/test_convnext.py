"""ConvNeXt backbone, SparK-style mask-aware layers, official-weights loading."""
from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch

from unipad.artifacts.export import export_pretrained
from unipad.encoders.camera_convnext import (
    ConvNeXt,
    load_convnext_weights,
    official_to_unipad_key,
    unipad_to_official_key,
)
from unipad.encoders.masked_layers import MaskedBatchNorm2d, MaskedConv2d, MaskedLayerNorm2d, MaskedSequential
from unipad.masking.image_patches import ImagePatchMask, upsample_mask

TINY = {"depths": [1, 1, 2, 1], "dims": [16, 32, 64, 128]}
MICRO = {"depths": [1, 1, 1, 1], "dims": [8, 16, 32, 64]}
PRESETS = {  # name: (depths, dims, official parameter count incl. final norm + 1000-class head)
    "T": ([3, 3, 9, 3], [96, 192, 384, 768], 28_589_128),
    "S": ([3, 3, 27, 3], [96, 192, 384, 768], 50_223_688),
    "B": ([3, 3, 27, 3], [128, 256, 512, 1024], 88_591_464),
    "L": ([3, 3, 27, 3], [192, 384, 768, 1536], 197_767_336),
}


def randomise_(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Non-trivial weights everywhere (layer scale 1e-6 and zero biases would hide bugs)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=p.dtype) * 0.2 + (1.0 if p.dim() == 1 else 0.0) * 0.1)
    return model


def make(cfg=TINY, seed=0, **kw) -> ConvNeXt:
    torch.manual_seed(seed)
    return randomise_(ConvNeXt(**cfg, **kw), seed)  # float32: exact-zero / bit-equality tests need no float64


def images_and_mask(bn=3, hw=(64, 96), seed=0, ratio=0.4):
    g = torch.Generator().manual_seed(seed)
    img = torch.randn(bn, 3, *hw, generator=g)
    vis = ImagePatchMask(ratio, 32)(bn, hw, g)
    return img, vis


def level_masks(vis, outs, strides):
    return [upsample_mask(vis, o.shape[-2:], 32 // s) for o, s in zip(outs, strides)]


@pytest.mark.parametrize("hw", [(64, 96), (72, 100)])  # the second is not a multiple of 32
def test_masked_positions_exactly_zero_at_every_level(hw):
    m = make()
    img, vis = images_and_mask(hw=hw)
    outs = m(img, vis)
    H, W = hw
    assert [tuple(o.shape) for o in outs] == [
        (3, c, H // 4 // 2**i, W // 4 // 2**i) for i, c in enumerate(TINY["dims"])
    ]
    for o, v in zip(outs, level_masks(vis, outs, m.strides)):
        assert (o * ~v).abs().max() == 0  # exactly zero where masked
        assert (o.abs().sum(1, keepdim=True)[v] > 0).all()  # and alive where visible
    assert m.out_channels == TINY["dims"] and m.strides == [4, 8, 16, 32]


def test_every_intermediate_is_zero_where_masked():
    """Stem, every block and every downsampling layer: the residual stream is exactly zero at
    masked positions (otherwise bias constants would flow into visible cells)."""
    m = make()
    img, vis = images_and_mask(hw=(64, 96))
    seen = []

    def check(module, inputs, out):
        f = upsample_mask(vis, out.shape[-2:], out.shape[-2] // 2)  # h = 64 / stride -> 32 / stride = h / 2
        seen.append(type(module).__name__)
        assert (out * ~f).abs().max() == 0, type(module).__name__
        assert (out.abs().sum(1, keepdim=True)[f] > 0).all()

    hooks = [mod.register_forward_hook(check) for mod in [m.stem, *m.downsamples, *[b for s in m.stages for b in s]]]
    m(img, vis)
    for h in hooks:
        h.remove()
    assert seen.count("ConvNeXtBlock") == sum(TINY["depths"]) and seen.count("Downsample") == 3


def test_visible_outputs_ignore_masked_pixels_and_remasking_matters():
    m = make()
    img, vis = images_and_mask()
    pix = ImagePatchMask(0.4, 32).pixels(vis, img.shape[-2:])
    other = torch.where(pix, img, torch.randn_like(img) * 5.0)
    a, b = m(img, vis), m(other, vis)
    for x, y in zip(a, b):
        assert torch.equal(x, y)  # bit-identical: no information from masked patches
    # the perturbation does reach visible positions of a dense network ...
    dense_a, dense_b = m(img), m(other)
    vmask = level_masks(vis, dense_a, m.strides)
    assert any((x - y)[v.expand_as(x)].abs().max() > 1e-3 for x, y, v in zip(dense_a, dense_b, vmask))
    # ... and zero-filling the input alone is not SparK: biases/norm shifts leak into the visible area
    zero_filled = m(img * pix)
    assert (zero_filled[0] * ~vmask[0]).abs().max() > 1e-3
    assert any((x - y)[v.expand_as(x)].abs().max() > 1e-6 for x, y, v in zip(a, zero_filled, vmask))


def test_stem_alone_does_not_leak_masked_pixels():
    """Without the input zeroing the patch-aligned stem + re-masking already isolate visible cells."""
    m = make()
    img, vis = images_and_mask()
    pix = ImagePatchMask(0.4, 32).pixels(vis, img.shape[-2:])
    other = torch.where(pix, img, torch.randn_like(img) * 5.0)
    v0 = upsample_mask(vis, (16, 24), 8)
    assert torch.equal(m.stem(img, v0), m.stem(other, v0))


def test_all_visible_equals_dense():
    m = make()
    img, _ = images_and_mask()
    vis = torch.ones(3, 1, 2, 3, dtype=torch.bool)
    for x, y in zip(m(img, vis), m(img)):
        assert torch.equal(x, y)


def test_gradients_and_drop_path_keep_mask():
    m = make(drop_path_rate=0.5)
    m.train()
    img, vis = images_and_mask()
    img.requires_grad_(True)
    outs = m(img, vis)
    for o, v in zip(outs, level_masks(vis, outs, m.strides)):
        assert (o * ~v).abs().max() == 0
    sum(o.square().sum() for o in outs).backward()
    pix = ImagePatchMask(0.4, 32).pixels(vis, img.shape[-2:])
    assert img.grad[~pix.expand_as(img)].abs().max() == 0 and img.grad.abs().max() > 0
    assert all(p.grad is not None for p in m.parameters())


def test_out_indices_and_bad_inputs():
    m = make(out_indices=[1, 3])
    img, vis = images_and_mask()
    outs = m(img, vis)
    assert [o.shape[1] for o in outs] == [32, 128] and m.out_channels == [32, 128] and m.strides == [8, 32]
    with pytest.raises(ValueError, match="visible: expected bool"):
        m(img, vis[:, :, :1])
    with pytest.raises(ValueError, match="images: expected"):
        m(img[:, :2])
    with pytest.raises(ValueError, match="out_indices="):
        ConvNeXt(**MICRO, out_indices=[2, 1])
    with pytest.raises(ValueError, match="depths="):
        ConvNeXt(depths=[1, 1, 1], dims=[8, 16, 32, 64])


def test_frozen_stages():
    m = ConvNeXt(**MICRO, frozen_stages=1, drop_path_rate=0.5)
    frozen = {n for n, p in m.named_parameters() if not p.requires_grad}
    prefixes = ("stem.", "stages.0.", "downsamples.0.", "stages.1.")
    assert frozen == {n for n, _ in m.named_parameters() if n.startswith(prefixes)}
    m.train()
    assert not m.stem.training and not m.stages[1].training and m.stages[2].training and m.out_norms.training
    assert ConvNeXt(**MICRO).stem[0].weight.requires_grad


def test_freezing_without_weights_warns_once(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="unipad"):
        ConvNeXt(**MICRO, frozen_stages=1)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "frozen_stages=1 with encoder.init=random" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()  # one line
    caplog.clear()
    path = tmp_path / "w.pth"
    torch.save(ConvNeXt(**MICRO).state_dict(), path)
    with caplog.at_level(logging.WARNING, logger="unipad"):
        ConvNeXt(**MICRO, frozen_stages=1, init="file", weights=str(path))  # weights loaded: frozen on purpose
        ConvNeXt(**MICRO)  # nothing frozen
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_stage4_only_returns_one_stride32_map_and_keeps_the_mask():
    """The official camera pre-training: out_indices=(3), one [BN, C3, H/32, W/32] map (one output norm)."""
    m = make(out_indices=[3])
    img, vis = images_and_mask()
    outs = m(img, vis)
    H, W = img.shape[-2:]
    assert len(outs) == 1 and tuple(outs[0].shape) == (img.shape[0], 128, H // 32, W // 32)
    assert m.out_channels == [128] and m.strides == [32] and list(m.out_norms) == ["3"]
    assert (outs[0] * ~vis).abs().max() == 0  # masked patches stay exactly zero
    full = make(out_indices=[0, 1, 2, 3])
    full.load_state_dict(m.state_dict(), strict=False)  # same trunk weights, extra output norms
    assert torch.equal(full(img, vis)[3], outs[0])


@pytest.mark.parametrize("name", list(PRESETS))
def test_size_presets_shapes_and_parameter_counts(name):
    depths, dims, official = PRESETS[name]
    with torch.device("meta"):  # no memory, no compute: shapes and counts only
        m = ConvNeXt(depths, dims)
        outs = m(torch.zeros(2, 3, 928, 1600), torch.ones(2, 1, 29, 50, dtype=torch.bool))
    assert [tuple(o.shape) for o in outs] == [(2, c, 232 // 2**i, 400 // 2**i) for i, c in enumerate(dims)]
    n = sum(p.numel() for p in m.parameters())
    out_norms = sum(p.numel() for p in m.out_norms.parameters())
    assert out_norms == 2 * sum(dims)
    # the official classifier = this backbone - our output norms + final LN (2 C3) + head (1000 C3 + 1000)
    assert n - out_norms + 2 * dims[-1] + 1000 * dims[-1] + 1000 == official


def test_tiny_presets_run_float32():
    for cfg in (TINY, MICRO):
        m = ConvNeXt(**cfg)
        vis = ImagePatchMask()(2, (32, 64), torch.Generator().manual_seed(0))
        outs = m(torch.randn(2, 3, 32, 64), vis)
        assert [o.shape[1] for o in outs] == cfg["dims"] and outs[-1].shape[-2:] == (1, 2)


# --- weights -----------------------------------------------------------------------------


def official_state_dict(model: ConvNeXt, with_classifier: bool = True) -> dict[str, torch.Tensor]:
    sd = {unipad_to_official_key(k): v.clone() for k, v in model.state_dict().items()}
    if with_classifier:
        c = model.dims[-1]
        sd.update({"norm.weight": torch.ones(c), "norm.bias": torch.zeros(c),
                   "head.weight": torch.zeros(1000, c), "head.bias": torch.zeros(1000)})
    return sd


def test_official_key_names():
    assert official_to_unipad_key("downsample_layers.0.0.weight") == "stem.0.weight"
    assert official_to_unipad_key("downsample_layers.0.1.bias") == "stem.1.bias"
    assert official_to_unipad_key("downsample_layers.1.0.weight") == "downsamples.0.norm.weight"
    assert official_to_unipad_key("downsample_layers.3.1.bias") == "downsamples.2.conv.bias"
    assert official_to_unipad_key("stages.2.8.gamma") == "stages.2.8.layer_scale"
    assert official_to_unipad_key("stages.2.8.pwconv1.weight") == "stages.2.8.pwconv1.weight"
    assert official_to_unipad_key("norm3.weight") == "out_norms.3.weight"
    assert official_to_unipad_key("norm.weight") is None and official_to_unipad_key("head.bias") is None
    m = ConvNeXt(**MICRO)
    for k in m.state_dict():
        assert official_to_unipad_key(unipad_to_official_key(k)) == k


@pytest.mark.parametrize("wrap", ["raw", "model", "state_dict"])
def test_weights_round_trip_official_naming(tmp_path, caplog, wrap):
    src = make(MICRO, seed=1)
    sd = official_state_dict(src)
    if wrap == "raw":
        obj = {"backbone." + k: v for k, v in sd.items()}
    else:
        obj = {wrap: {"module." + k: v for k, v in sd.items()}, "epoch": 3}
    path = tmp_path / "convnext_official.pth"
    torch.save(obj, path)
    with caplog.at_level(logging.INFO, logger="unipad"):
        dst = ConvNeXt(**MICRO, init="file", weights=str(path), weights_strict=True)
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k
    assert "4 unexpected" in caplog.text and "convnext_official.pth" in caplog.text
    assert "scheme official (auto-detected)" in caplog.text
    report = dst.init_report
    assert report.unexpected["camera_encoder"] == ["head.bias", "head.weight", "norm.bias", "norm.weight"]
    assert report.missing["camera_encoder"] == [] and report.mismatched["camera_encoder"] == []
    assert (dst.init, dst.init_source, dst.init_scheme) == ("file", str(path), "official")
    assert dst.init_keymap["stem.0.weight"] == "downsample_layers.0.0.weight" and len(dst.init_keymap) == len(sd) - 4


def test_weights_missing_mismatched_and_strict(tmp_path):
    src = make(MICRO, seed=2)
    sd = {k: v for k, v in official_state_dict(src).items() if not k.startswith("norm0")}  # IN-1k file: no norm{i}
    sd["stages.3.0.dwconv.weight"] = torch.zeros(64, 1, 5, 5)  # wrong kernel size
    path = tmp_path / "w.pth"
    torch.save({"state_dict": sd}, path)
    dst = ConvNeXt(**MICRO)
    before = dst.out_norms["0"].weight.clone()
    report = load_convnext_weights(dst, path, strict=False).report
    assert report.missing["camera_encoder"] == ["out_norms.0.bias", "out_norms.0.weight"]
    assert report.mismatched["camera_encoder"] == ["stages.3.0.dwconv.weight"]
    assert torch.equal(dst.out_norms["0"].weight, before)  # kept its initialisation
    assert torch.equal(dst.stages[0][0].pwconv1.weight, src.stages[0][0].pwconv1.weight)
    assert not torch.equal(dst.stages[3][0].dwconv.weight[:, :, :5, :5], sd["stages.3.0.dwconv.weight"])
    # strict: the missing output norms are allowed (no classifier has them), the trunk mismatch is not
    with pytest.raises(ValueError, match=r"encoder.weights=.*0 missing, 1 shape-mismatched and 0 extra trunk keys .*\[64, 1, 5, 5\]"):
        ConvNeXt(**MICRO, init="file", weights=str(path), weights_strict=True)
    del sd["stages.3.0.dwconv.weight"], sd["stages.2.0.norm.bias"]
    torch.save(sd, path)
    with pytest.raises(ValueError, match=r"2 missing, 0 shape-mismatched and 0 extra .*stages.2.0.norm.bias"):
        ConvNeXt(**MICRO, init="file", weights=str(path), weights_strict=True)
    del sd["stages.2.0.norm.weight"]  # no trunk key missing once stage 2 gets back what it lacks
    back = ("stages.2.0.norm.", "stages.3.0.dw")
    sd.update({k: v for k, v in official_state_dict(src).items() if k.startswith(back)})
    torch.save(sd, path)
    ConvNeXt(**MICRO, init="file", weights=str(path), weights_strict=True)


def one_line_error(match: str, **kw) -> str:
    with pytest.raises(ValueError, match=match) as e:
        ConvNeXt(**MICRO, **kw)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_init_choice_errors(tmp_path):
    path = tmp_path / "w.pth"
    torch.save(ConvNeXt(**MICRO).state_dict(), path)
    one_line_error(r"encoder.weights=.*w.pth is set but encoder.init=random: use encoder.init=file", weights=str(path))
    one_line_error(r"encoder.init=file needs encoder.weights=PATH \(an ImageNet ConvNeXt checkpoint\); got None",
                   init="file")
    one_line_error(r"encoder.init=stage needs encoder.weights=PATH \(a unipad pretrained.pt export\)", init="stage")
    one_line_error(r"encoder.init='imagenet': expected one of random, file, stage", init="imagenet")
    one_line_error(r"encoder.weights_scheme='mmcls': expected one of auto, official, timm, torchvision, spark, unipad",
                   init="file", weights=str(path), weights_scheme="mmcls")
    one_line_error(r"encoder.weights=.*nope.pth: file not found", init="file", weights=str(tmp_path / "nope.pth"))
    one_line_error(r"encoder.weights=.*nope.pt \(encoder.init=stage\): file not found", init="stage",
                   weights=str(tmp_path / "nope.pt"))
    m = ConvNeXt(**MICRO)
    assert (m.init, m.init_source, m.init_scheme, m.init_report, m.init_keymap) == ("random", None, None, None, {})


def test_init_stage_loads_the_camera_encoder_part_strictly(tmp_path, caplog):
    src = make(MICRO, seed=5)
    path = tmp_path / "pretrained.pt"
    export_pretrained(path, {"camera_encoder": src, "fpn": torch.nn.Linear(2, 2)}, config={"encoder": {}})
    with caplog.at_level(logging.INFO, logger="unipad"):
        dst = ConvNeXt(**MICRO, init="stage", weights=str(path), frozen_stages=0)
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k
    assert (dst.init, dst.init_source, dst.init_scheme) == ("stage", str(path), "stage")
    assert dst.init_report.loaded == ["camera_encoder"] and dst.init_keymap == {k: k for k in src.state_dict()}
    assert "encoder.init=stage from" in caplog.text and "60 of 60 source keys -> 60 of 60 encoder keys" in caplog.text
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]  # frozen on loaded weights: no warning
    # every key must match: another size, fewer output norms (unexpected keys), a key the export lacks
    with pytest.raises(ValueError, match=r"part 'camera_encoder' does not match this encoder \(0 missing, 0 "
                       r"unexpected, 13 mismatched; mismatched: \['downsamples.2.conv.bias'.*another encoder size"):
        ConvNeXt(depths=[1, 1, 1, 1], dims=[8, 16, 32, 32], init="stage", weights=str(path))
    # fewer returned levels: the output norms of the others are the only keys left unused (a 2D stage returns all 4)
    fewer = ConvNeXt(**{**MICRO, "out_indices": [3]}, init="stage", weights=str(path))
    assert torch.equal(fewer.out_norms["3"].weight, src.out_norms["3"].weight)
    payload = torch.load(path, weights_only=False)
    del payload["parts"]["camera_encoder"]["stem.0.bias"]
    torch.save(payload, path)
    one_line_error(r"encoder.weights=.*pretrained.pt \(encoder.init=stage\): part 'camera_encoder' does not match "
                   r"this encoder \(1 missing, 0 unexpected, 0 mismatched; missing: \['stem.0.bias'\]\)",
                   init="stage", weights=str(path))
    del payload["parts"]["camera_encoder"]
    torch.save(payload, path)
    one_line_error(r"\(encoder.init=stage\): has no part 'camera_encoder' \(it has \['fpn'\]\)", init="stage",
                   weights=str(path))
    torch.save(src.state_dict(), path)
    one_line_error(r"\(encoder.init=stage\): not a unipad export", init="stage", weights=str(path))


def test_encoder_configs_name_the_init_choice():
    import inspect

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parents[3] / "conf" / "encoder"
    params = set(inspect.signature(ConvNeXt).parameters)
    files = sorted(conf.glob("convnext_*.yaml"))
    sizes = {"convnext_t", "convnext_s", "convnext_b", "convnext_l", "convnext_nano", "convnext_pico"}
    assert {f.stem for f in files} >= sizes
    for f in files:
        cfg = OmegaConf.load(f)
        assert cfg.init == "random" and cfg.weights is None and cfg.weights_scheme == "auto", f.name
        assert set(cfg) - {"_target_"} <= params, f.name
    m = instantiate(OmegaConf.load(conf / "convnext_pico.yaml"))
    assert isinstance(m, ConvNeXt) and m.init == "random"


# --- masked layers -----------------------------------------------------------------------


def test_masked_batchnorm_uses_visible_positions_only():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 3, 4, 5, generator=g, dtype=torch.float64) * 2 + 1
    vis = torch.rand(2, 1, 4, 5, generator=g) > 0.4
    x = x * vis  # masked inputs are zero, as inside the network
    bn = MaskedBatchNorm2d(3, momentum=0.5).double()
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([1.0, 2.0, 0.5]))
        bn.bias.copy_(torch.tensor([0.1, -0.2, 0.3]))
    y = bn(x, vis)
    sel = x.permute(0, 2, 3, 1)[vis[:, 0]]  # [M, C] visible values
    mean, var = sel.mean(0), sel.var(0, unbiased=False)
    expected = (x - mean[:, None, None]) / torch.sqrt(var[:, None, None] + bn.eps)
    expected = (expected * bn.weight[:, None, None] + bn.bias[:, None, None]) * vis
    assert torch.allclose(y, expected, atol=1e-12)
    assert (y * ~vis).abs().max() == 0
    assert torch.allclose(bn.running_mean, 0.5 * mean, atol=1e-12)
    assert torch.allclose(bn.running_var, 0.5 + 0.5 * sel.var(0, unbiased=True), atol=1e-12)
    dense_stats = torch.nn.BatchNorm2d(3).double()(x) * vis
    assert not torch.allclose(dense_stats, MaskedBatchNorm2d(3).double()(x, vis))  # zeros would bias dense stats
    bn.eval()
    y_eval = bn(x, vis)
    ref = torch.nn.functional.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)
    assert torch.allclose(y_eval, ref * vis, atol=1e-12)
    assert torch.equal(MaskedBatchNorm2d(3).double()(x), torch.nn.BatchNorm2d(3).double()(x))


def test_masked_sequential_and_layernorm2d():
    torch.manual_seed(0)
    seq = MaskedSequential(MaskedConv2d(2, 4, 2, stride=2), MaskedLayerNorm2d(4), torch.nn.GELU()).double()
    x = torch.randn(1, 2, 6, 6, dtype=torch.float64)
    vis = torch.tensor([[[[True, False, True], [False, True, True], [True, True, False]]]])
    y = seq(x, vis)
    assert (y * ~vis).abs().max() == 0
    conv = torch.nn.functional.conv2d(x, seq[0].weight, seq[0].bias, stride=2)
    ln = torch.nn.functional.layer_norm(conv.permute(0, 2, 3, 1), (4,), seq[1].weight, seq[1].bias, seq[1].eps)
    assert torch.allclose(y, torch.nn.functional.gelu(ln.permute(0, 3, 1, 2)) * vis, atol=1e-12)
    with pytest.raises(ValueError, match="visible: shape"):
        seq(x, vis[:, :, :2])
