"""ImageNet ConvNeXt key schemes (official / timm / torchvision / spark / unipad) -> the encoder's keys.

The fixtures are generated here from each scheme's own module names and shapes (written out below, not from
the mapping under test), filled with random tensors and saved with torch.save: no downloads.
"""
from __future__ import annotations

import contextlib
import logging

import pytest
import torch
import torch.nn.functional as F

from unipad.encoders.camera_convnext import ConvNeXt, load_convnext_weights
from unipad.encoders.convnext_keys import SCHEMES, detect_scheme, map_state_dict, read_weights_file

T = {"depths": [3, 3, 9, 3], "dims": [96, 192, 384, 768]}
S = {"depths": [3, 3, 27, 3], "dims": [96, 192, 384, 768]}
SMALL = {"depths": [1, 1, 2, 1], "dims": [16, 32, 64, 128]}
IMAGENET = ("official", "timm", "torchvision", "spark")

# our block tensor -> its name inside a block of each scheme
BLOCK_NAMES = {
    "official": {"dwconv": "dwconv", "norm": "norm", "pwconv1": "pwconv1", "pwconv2": "pwconv2",
                 "layer_scale": "gamma"},
    "timm": {"dwconv": "conv_dw", "norm": "norm", "pwconv1": "mlp.fc1", "pwconv2": "mlp.fc2", "layer_scale": "gamma"},
    "torchvision": {"dwconv": "block.0", "norm": "block.2", "pwconv1": "block.3", "pwconv2": "block.5",
                    "layer_scale": "layer_scale"},
}


def layout(scheme: str, depths, dims, classifier: bool = True) -> list[tuple[str, tuple, str | None, tuple]]:
    """(source key, source shape, our key or None, our shape) for every tensor of the scheme's classifier
    model, as facebookresearch / timm / torchvision / SparK name them. SparK saves no classifier."""
    fam = "official" if scheme == "spark" else scheme
    rows: list[tuple[str, tuple, str | None, tuple]] = []

    def add(src, shape, ours=None, our_shape=None):
        rows.append((src, tuple(shape), ours, tuple(our_shape or shape)))

    stem = {"official": "downsample_layers.0", "timm": "stem", "torchvision": "features.0"}[fam]
    add(f"{stem}.0.weight", (dims[0], 3, 4, 4), "stem.0.weight")
    add(f"{stem}.0.bias", (dims[0],), "stem.0.bias")
    add(f"{stem}.1.weight", (dims[0],), "stem.1.weight")
    add(f"{stem}.1.bias", (dims[0],), "stem.1.bias")
    for k in (1, 2, 3):
        down = {"official": f"downsample_layers.{k}", "timm": f"stages.{k}.downsample",
                "torchvision": f"features.{2 * k}"}[fam]
        add(f"{down}.0.weight", (dims[k - 1],), f"downsamples.{k - 1}.norm.weight")
        add(f"{down}.0.bias", (dims[k - 1],), f"downsamples.{k - 1}.norm.bias")
        add(f"{down}.1.weight", (dims[k], dims[k - 1], 2, 2), f"downsamples.{k - 1}.conv.weight")
        add(f"{down}.1.bias", (dims[k],), f"downsamples.{k - 1}.conv.bias")
    for i, (depth, c) in enumerate(zip(depths, dims)):
        for j in range(depth):
            block = {"official": f"stages.{i}.{j}", "timm": f"stages.{i}.blocks.{j}",
                     "torchvision": f"features.{2 * i + 1}.{j}"}[fam]
            names = BLOCK_NAMES[fam]
            for part, shapes in (("dwconv", [(c, 1, 7, 7), (c,)]), ("norm", [(c,), (c,)]),
                                 ("pwconv1", [(4 * c, c), (4 * c,)]), ("pwconv2", [(c, 4 * c), (c,)])):
                add(f"{block}.{names[part]}.weight", shapes[0], f"stages.{i}.{j}.{part}.weight")
                add(f"{block}.{names[part]}.bias", shapes[1], f"stages.{i}.{j}.{part}.bias")
            ls_shape = (c, 1, 1) if fam == "torchvision" else (c,)
            add(f"{block}.{names['layer_scale']}", ls_shape, f"stages.{i}.{j}.layer_scale", (c,))
    if classifier and scheme != "spark":
        c = dims[-1]
        norm, fc = {"official": ("norm", "head"), "timm": ("head.norm", "head.fc"),
                    "torchvision": ("classifier.0", "classifier.2")}[fam]
        add(f"{norm}.weight", (c,))
        add(f"{norm}.bias", (c,))
        add(f"{fc}.weight", (1000, c))
        add(f"{fc}.bias", (1000,))
    return rows


def fill(rows, flat: torch.Tensor) -> dict[str, torch.Tensor]:
    """The layout's tensors as consecutive slices of ``flat`` (distinct random values everywhere)."""
    out, at = {}, 0
    for src, shape, _, _ in rows:
        n = torch.Size(shape).numel()
        out[src] = flat[at:at + n].view(shape)
        at += n
    assert at <= flat.numel()
    return out


def random_state(rows, seed=0, dtype=torch.float32) -> dict[str, torch.Tensor]:
    n = sum(torch.Size(r[1]).numel() for r in rows)
    return fill(rows, torch.randn(n, generator=torch.Generator().manual_seed(seed), dtype=dtype))


def trunk_keys(model: torch.nn.Module) -> set[str]:
    return {k for k in model.state_dict() if not k.startswith("out_norms.")}


@pytest.fixture(scope="module")
def convnext_t():
    """One ConvNeXt-T for the full-size loads: built on the meta device (no init cost), then allocated."""
    with torch.device("meta"):
        model = ConvNeXt(**T)
    return model.to_empty(device="cpu")


@pytest.fixture(scope="module")
def t_values():
    """Random values for every tensor of a ConvNeXt-T classifier, drawn once (the schemes only rename them)."""
    n = max(sum(torch.Size(r[1]).numel() for r in layout(s, **T)) for s in IMAGENET)
    return torch.randn(n, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("scheme", IMAGENET)
def test_full_convnext_t_file_lands_where_the_scheme_says(scheme, convnext_t, t_values, tmp_path, caplog):
    rows = layout(scheme, **T)
    state = fill(rows, t_values)
    path = tmp_path / f"convnext_tiny_{scheme}.pth"
    torch.save({"model": state} if scheme == "official" else state, path)  # facebookresearch wraps in "model"
    with caplog.at_level(logging.INFO, logger="unipad"):
        result = load_convnext_weights(convnext_t, path)
    assert result.scheme == scheme and result.auto
    assert f"scheme {scheme} (auto-detected)" in caplog.text
    own = convnext_t.state_dict()
    for src, _, ours, our_shape in rows:
        if ours is not None:
            assert own[ours].shape == our_shape and torch.equal(own[ours], state[src].reshape(our_shape)), (src, ours)
    assert set(result.keymap) == trunk_keys(convnext_t) == {r[2] for r in rows if r[2]}
    assert all(result.keymap[r[2]] == r[0] for r in rows if r[2])
    report = result.report
    assert report.missing["camera_encoder"] == sorted(k for k in own if k.startswith("out_norms."))
    assert report.unexpected["camera_encoder"] == sorted(r[0] for r in rows if r[2] is None)
    assert report.mismatched["camera_encoder"] == [] and report.loaded == ["camera_encoder"]


@pytest.mark.parametrize("size", ["T", "S", "small"])
@pytest.mark.parametrize("scheme", IMAGENET)
def test_key_tables_map_onto_every_trunk_key(scheme, size):
    """Names and shapes only (meta tensors): every source tensor has one destination of its shape."""
    cfg = {"T": T, "S": S, "small": SMALL}[size]
    rows = layout(scheme, **cfg)
    state = {src: torch.empty(shape, device="meta") for src, shape, _, _ in rows}
    assert detect_scheme(state) == [scheme]
    mapped, unexpected = map_state_dict(state, scheme)
    with torch.device("meta"):
        own = ConvNeXt(**cfg).state_dict()
    assert set(mapped) == {k for k in own if not k.startswith("out_norms.")}
    for src, _, ours, our_shape in rows:
        if ours is not None:
            assert mapped[ours][0] == src and mapped[ours][1].shape == own[ours].shape == our_shape
    assert unexpected == sorted(r[0] for r in rows if r[2] is None)
    n_blocks = sum(cfg["depths"])
    assert len(mapped) == 4 + 3 * 4 + 9 * n_blocks  # stem, downsamples, blocks


@contextlib.contextmanager
def default_dtype(dtype):
    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def ln_channels_first(x, w, b, eps=1e-6):
    u = x.mean(1, keepdim=True)
    s = (x - u).pow(2).mean(1, keepdim=True)
    return w[:, None, None] * ((x - u) / torch.sqrt(s + eps)) + b[:, None, None]


def official_convnext(sd: dict[str, torch.Tensor], x: torch.Tensor, depths) -> list[torch.Tensor]:
    """The facebookresearch / SparK ConvNeXt forward written out from a raw state dict: the stage outputs."""
    outs = []
    for i in range(4):
        d = f"downsample_layers.{i}."
        if i == 0:  # stem: 4x4 stride-4 conv, then LayerNorm
            x = F.conv2d(x, sd[d + "0.weight"], sd[d + "0.bias"], stride=4)
            x = ln_channels_first(x, sd[d + "1.weight"], sd[d + "1.bias"])
        else:  # LayerNorm, then 2x2 stride-2 conv
            x = ln_channels_first(x, sd[d + "0.weight"], sd[d + "0.bias"])
            x = F.conv2d(x, sd[d + "1.weight"], sd[d + "1.bias"], stride=2)
        for j in range(depths[i]):
            p = f"stages.{i}.{j}."
            y = F.conv2d(x, sd[p + "dwconv.weight"], sd[p + "dwconv.bias"], padding=3, groups=x.shape[1])
            y = y.permute(0, 2, 3, 1)
            y = F.layer_norm(y, (x.shape[1],), sd[p + "norm.weight"], sd[p + "norm.bias"], eps=1e-6)
            y = F.linear(F.gelu(F.linear(y, sd[p + "pwconv1.weight"], sd[p + "pwconv1.bias"])),
                         sd[p + "pwconv2.weight"], sd[p + "pwconv2.bias"])
            y = sd[p + "gamma"] * y
            x = x + y.permute(0, 3, 1, 2)
        outs.append(x)
    return outs


def test_spark_file_gives_the_official_block_formula(tmp_path):
    """A SparK-style file (small variant, float64) loaded by init=file computes the official ConvNeXt forward;
    the output norms, which the file lacks, are at their init (weight 1, bias 0)."""
    rows = layout("spark", **SMALL)
    state = random_state(rows, seed=3, dtype=torch.float64)
    for k, v in state.items():  # LN weights near 1, layer scales of order 0.5: every block matters
        if k.endswith("gamma"):
            v.mul_(0.3).add_(0.5)
        elif ".norm." in k or k.startswith(("downsample_layers.0.1", "downsample_layers.1.0", "downsample_layers.2.0",
                                             "downsample_layers.3.0")):
            v.mul_(0.2).add_(1.0 if k.endswith("weight") else 0.0)
        else:
            v.mul_(0.2)
    path = tmp_path / "convnextS_1kpretrained_official_style.pth"
    torch.save(state, path)
    with default_dtype(torch.float64):
        model = ConvNeXt(**SMALL, init="file", weights=str(path)).eval()
    assert model.init_scheme == "spark" and model.stem[0].weight.dtype == torch.float64
    img = torch.randn(2, 3, 64, 96, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ours = model(img)
    ref = official_convnext(state, img, SMALL["depths"])
    for o, r, c in zip(ours, ref, SMALL["dims"]):
        expected = ln_channels_first(r, torch.ones(c, dtype=torch.float64), torch.zeros(c, dtype=torch.float64))
        assert o.shape == expected.shape and torch.allclose(o, expected, rtol=0, atol=1e-10)
    assert ref[-1].abs().max() > 1.0  # not a vanishing signal


def test_spark_withdecoder_file_and_unipad_checkpoint_prefixes(tmp_path):
    rows = layout("spark", **SMALL)
    state = random_state(rows, seed=4)
    decoder = {"dense_decoder.dec.0.up_sample.weight": torch.randn(128, 64, 4, 4),
               "densify_norms.0.weight": torch.ones(128),
               "densify_projs.1.weight": torch.randn(64, 64, 3, 3), "mask_tokens.0": torch.zeros(1, 128, 1, 1),
               "imn_m": torch.zeros(1, 3, 1, 1)}
    module = {"sparse_encoder.sp_cnn." + k: v for k, v in state.items()} | decoder | {"config": {"mask_ratio": 0.6}}
    path = tmp_path / "cnxS_withdecoder_1kpretrained_spark_style.pth"
    torch.save({"module": module, "optimizer": {"state": {}}, "arch": "convnext_small", "is_pretrain": True}, path)
    model = ConvNeXt(**SMALL, init="file", weights=str(path))
    assert model.init_scheme == "spark" and model.init_report.unexpected["camera_encoder"] == sorted(decoder)
    for src, _, ours, _ in rows:
        assert torch.equal(model.state_dict()[ours], state[src])
    # an official UniPAD checkpoint: the backbone under img_backbone. (with its output norms), other parts beside it
    official = {k: v for k, v in random_state(layout("official", **SMALL, classifier=False), seed=5).items()}
    official |= {f"norm{i}.{t}": torch.randn(c) for i, c in enumerate(SMALL["dims"]) for t in ("weight", "bias")}
    path = tmp_path / "uvtr_cam_pretrain.pth"
    checkpoint = {"img_backbone." + k: v for k, v in official.items()} | {"pts_bbox_head.w": torch.ones(2)}
    torch.save({"state_dict": checkpoint, "meta": {"epoch": 12}}, path)
    model = ConvNeXt(**SMALL, init="file", weights=str(path), weights_strict=True)
    assert model.init_scheme == "official" and model.init_report.missing["camera_encoder"] == []
    assert model.init_report.unexpected["camera_encoder"] == ["pts_bbox_head.w"]
    assert torch.equal(model.out_norms["2"].bias, official["norm2.bias"])


def test_timm_conv_mlp_weights_become_linear_and_unipad_names_load_as_is(tmp_path):
    rows = layout("timm", **SMALL)
    state = random_state(rows, seed=6)
    conv_mlp = {k: (v[:, :, None, None] if ".mlp.fc" in k and k.endswith("weight") else v) for k, v in state.items()}
    path = tmp_path / "convnext_nano_ols.pth"
    torch.save(conv_mlp, path)
    model = ConvNeXt(**SMALL, init="file", weights=str(path), weights_scheme="timm", weights_strict=True)
    assert torch.equal(model.stages[2][1].pwconv1.weight, state["stages.2.blocks.1.mlp.fc1.weight"])
    assert model.init_scheme == "timm" and not model.init_report.mismatched["camera_encoder"]
    src = ConvNeXt(**SMALL)
    torch.save(src.state_dict(), path)
    model = ConvNeXt(**SMALL, init="file", weights=str(path), weights_strict=True)
    assert model.init_scheme == "unipad" and model.init_report.missing["camera_encoder"] == []
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in src.state_dict().items())


def test_a_deeper_checkpoint_is_refused_when_strict_and_warned_about_otherwise(tmp_path, caplog):
    deeper = {"depths": [1, 1, 3, 1], "dims": SMALL["dims"]}  # one block more in stage 2 than SMALL
    rows = layout("timm", **deeper)
    state = random_state(rows, seed=7)
    path = tmp_path / "deeper.pth"
    torch.save(state, path)
    _one_line_error(r"0 missing, 0 shape-mismatched and 9 extra trunk keys under scheme timm \(e.g. "
                    r"\['stages.2.blocks.2.conv_dw.bias'.*another ConvNeXt size", init="file", weights=str(path),
                    weights_strict=True)
    with caplog.at_level(logging.WARNING, logger="unipad"):
        model = ConvNeXt(**SMALL, init="file", weights=str(path))
    assert "9 extra trunk keys" in caplog.text
    assert torch.equal(model.stages[2][1].pwconv2.bias, state["stages.2.blocks.1.mlp.fc2.bias"])
    assert "stages.2.blocks.2.gamma" in model.init_report.unexpected["camera_encoder"]


def test_detect_scheme():
    official = [r[0] for r in layout("official", **SMALL)]
    assert detect_scheme(official) == ["official"]
    assert detect_scheme([k for k in official if not k.startswith(("head.", "norm."))]) == ["spark"]  # headless
    assert detect_scheme([*official[:8], "norm3.weight"]) == ["official"]  # a detection backbone's output norms
    assert detect_scheme([*official[:8], "fc.weight"]) == ["spark"]  # SparK's fine-tuned classifier
    assert detect_scheme(official, stripped={"sparse_encoder.sp_cnn."}) == ["spark"]
    assert detect_scheme([r[0] for r in layout("timm", **SMALL)]) == ["timm"]
    assert detect_scheme([r[0] for r in layout("torchvision", **SMALL)]) == ["torchvision"]
    assert detect_scheme(list(ConvNeXt(**SMALL).state_dict())) == ["unipad"]
    assert detect_scheme(["features.0.0.weight", "downsample_layers.0.0.weight"]) == ["torchvision", "spark"]
    assert detect_scheme(["conv1.weight", "fc.bias"]) == []
    assert set(SCHEMES) == {"official", "timm", "torchvision", "spark", "unipad"}


def _one_line_error(match: str, **kw):
    with pytest.raises(ValueError, match=match) as e:
        ConvNeXt(**SMALL, **kw)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_file_errors_name_the_file_and_what_was_expected(tmp_path):
    path = tmp_path / "resnet50.pth"
    torch.save({f"layer{i}.0.conv1.weight": torch.zeros(1) for i in range(8)}, path)
    msg = _one_line_error(r"encoder.weights=.*resnet50.pth: unknown ConvNeXt key layout \(first keys: \['layer0",
                          init="file", weights=str(path))
    assert "layer4.0.conv1.weight" in msg and "layer5" not in msg  # the first five keys
    torch.save({"features.0.0.weight": torch.zeros(1), "downsample_layers.0.0.weight": torch.zeros(1)}, path)
    _one_line_error(r"mixes the key layouts of torchvision and spark .*encoder.weights_scheme",
                    init="file", weights=str(path))
    torch.save({r[0]: torch.zeros(r[1]) for r in layout("official", **SMALL)}, path)
    _one_line_error(r"no key maps to this encoder under encoder.weights_scheme=torchvision",
                    init="file", weights=str(path), weights_scheme="torchvision")
    torch.save({"module.stem.0.weight": torch.zeros(1), "stem.0.weight": torch.zeros(1)}, path)
    _one_line_error(r"keys 'module.stem.0.weight' and 'stem.0.weight' both read as 'stem.0.weight'",
                    init="file", weights=str(path))
    nan = {r[0]: torch.zeros(r[1]) for r in layout("timm", **SMALL)}
    nan["stages.1.blocks.0.gamma"][3] = float("nan")
    torch.save(nan, path)
    _one_line_error(r"non-finite weights \(NaN/Inf\) in \['stages.1.blocks.0.gamma'\]", init="file", weights=str(path))
    torch.save([1, 2], path)
    _one_line_error(r"expected a state dict of tensors .*got list", init="file", weights=str(path))
    torch.save({"format_version": 1, "parts": {"camera_encoder": {}}}, path)
    _one_line_error(r"a unipad export \(pretrained.pt\).*encoder.init=stage", init="file", weights=str(path))
    path.write_bytes(b"not a torch file")
    _one_line_error(r"encoder.weights=.*resnet50.pth: cannot read", init="file", weights=str(path))
    _one_line_error(r"encoder.weights=.*nope.pth: file not found", init="file", weights=str(tmp_path / "nope.pth"))


def test_read_weights_file_unwraps_and_strips(tmp_path):
    path = tmp_path / "w.pth"
    torch.save({"state_dict": {"module.backbone.stem.0.weight": torch.ones(2), "meta": "x"}, "epoch": 1}, path)
    state, stripped = read_weights_file(path)
    assert list(state) == ["stem.0.weight"] and stripped == {"module.", "backbone."}
