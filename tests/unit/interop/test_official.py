"""Official UniPAD checkpoint -> unipad parts: key-for-key match with the paper preset, layouts, round trip,
the key report and the CLI's bad-input line."""
from __future__ import annotations

import subprocess
import sys

import pytest
import torch

import convert
from tests.conftest import ROOT
from tests.unit.interop.official_keys import camera_shapes, dense_shapes, lidar_shapes, official_state
from unipad.artifacts.export import read_pretrained
from unipad.interop.official import from_official, target_shapes, to_official

PROJ_BIAS, PROJ_MEAN = "pts_bbox_head.render_conv.0.bias", "pts_bbox_head.render_conv.1.running_mean"
REDUCE_BIAS, REDUCE_MEAN = "depth_net.reduce_conv.0.bias", "depth_net.reduce_conv.1.running_mean"


@pytest.fixture(scope="module")
def paper():
    """(config, part -> meta-device module, targets) of the paper preset, fusion = every part, built once."""
    config, modules = convert.paper_preset_modules("fusion")
    return config, modules, target_shapes(modules)


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_paper_preset_matches_official_key_for_key(paper, modality):
    _, modules, targets = paper
    state = official_state(modality)
    parts, report = from_official(state, targets, modality)
    want = {"lidar": {"lidar_encoder", "lidar_dense_encoder", "projection"},
            "camera": {"camera_encoder", "fpn", "view_transform", "projection"}}.get(modality)
    assert set(parts) == (want or {"lidar_encoder", "lidar_dense_encoder", "camera_encoder", "fpn", "view_transform",
                                   "projection"})
    assert not report.mismatched and not report.defaulted
    for name, sd in parts.items():
        assert not report.unfilled[name], (name, report.unfilled[name][:3])
        modules[name].load_state_dict(sd, strict=True, assign=True)  # every key, every shape
    if modality != "camera":
        assert len(parts["lidar_encoder"]) == len(lidar_shapes()) == 126
        assert len(parts["lidar_dense_encoder"]) == len(dense_shapes()) == 126
    if modality != "lidar":
        assert len(parts["camera_encoder"]) + len(parts["fpn"]) == len(camera_shapes()) == 346
    unused = {k for keys in report.unused.values() for k in keys}
    assert "pts_bbox_head.render_model.sdf_network.0.weight" in unused
    assert PROJ_BIAS not in unused and report.folded  # the conv bias is folded, not dropped
    if modality != "lidar":  # every official view-transform key is copied or folded (depth_net_shapes: 83 keys)
        assert not [k for k in unused if k.startswith(("input_proj.", "depth_net."))]
        assert len(parts["view_transform"]) == len(targets["view_transform"]) == 78


def test_round_trip_every_tensor(paper):
    _, _, targets = paper
    state = official_state("fusion", seed=1)
    parts, _ = from_official(state, targets, "fusion")
    back = to_official(parts)
    assert set(back) == set(state) - {k for k in state if k.startswith("pts_bbox_head.render_model.")}
    folded = {PROJ_BIAS, PROJ_MEAN, REDUCE_BIAS, REDUCE_MEAN} | {k for k in state if ".global_avg_pool." in k}
    for k, v in back.items():
        if k in folded:
            continue
        assert v.dtype == state[k].dtype and torch.equal(v, state[k]), k
    # the fold keeps running_mean - bias (the BN's input offset), so outputs are unchanged
    assert torch.allclose(back[PROJ_MEAN] - back[PROJ_BIAS], state[PROJ_MEAN] - state[PROJ_BIAS])
    assert torch.allclose(back[REDUCE_MEAN] - back[REDUCE_BIAS], state[REDUCE_MEAN] - state[REDUCE_BIAS])
    again, _ = from_official(back, targets, "fusion")  # ours -> official -> ours is exact (the pool: to rounding)
    for name, sd in parts.items():
        assert all(torch.allclose(sd[k], again[name][k], rtol=1e-6, atol=0) if ".pool." in k
                   else torch.equal(sd[k], again[name][k]) for k in sd), name


def test_known_answer_sparse_kernel_layout(paper):
    _, _, targets = paper
    state = official_state("lidar")
    state["pts_middle_encoder.conv_input.0.weight"][0, 1, 2, 3, 4] = 42.0        # [kz, ky, kx, C_in, C_out]
    state["pts_middle_encoder.encoder_layers.encoder_layer1.2.0.weight"][2, 0, 1, 5, 6] = 7.0  # 16 -> 32 down
    state["pts_middle_encoder.encoder_layers.encoder_layer2.0.conv1.weight"][1, 1, 1, 0, 2] = -3.0
    state["pts_middle_encoder.conv_out.0.weight"][0, 0, 0, 9, 11] = 5.0          # 1x1x1 128 -> 256
    state["pts_backbone.blocks.1.3.weight"][4, 5, 0, 1, 2] = 9.0
    parts, _ = from_official(state, targets, "lidar")
    lidar = parts["lidar_encoder"]
    assert lidar["stem.0.weight"][4, 0, 1, 2, 3] == 42.0                          # [C_out, kz, ky, kx, C_in]
    assert lidar["levels.1.0.0.weight"][6, 2, 0, 1, 5] == 7.0                     # the conv opening level 1
    assert lidar["levels.1.1.conv1.weight"][2, 1, 1, 1, 0] == -3.0                # level 1's first block
    assert lidar["neck.0.weight"][11, 9] == 5.0                                   # nn.Linear [C_out, C_in]
    assert parts["lidar_dense_encoder"]["stages.1.3.weight"][4, 5, 0, 1, 2] == 9.0


def test_spconv2_layout_is_detected(paper):
    _, _, targets = paper
    state = official_state("lidar")
    v2 = {k: (v.permute(4, 0, 1, 2, 3).contiguous() if k.startswith("pts_middle_encoder.") and v.dim() == 5 else v)
          for k, v in state.items()}
    a, _ = from_official(state, targets, "lidar")
    b, report = from_official(v2, targets, "lidar")
    assert all(torch.equal(a["lidar_encoder"][k], b["lidar_encoder"][k]) for k in a["lidar_encoder"])
    assert any("spconv2" in n for n in report.notes)


def test_missing_and_mismatched_keys_are_reported(paper):
    _, _, targets = paper
    state = official_state("lidar")
    del state["pts_middle_encoder.encoder_layers.encoder_layer3.1.conv2.weight"]
    del state["pts_backbone.blocks.0.1.num_batches_tracked"]                       # defaulted to 0
    state["pts_neck.deblocks.2.0.weight"] = torch.zeros(512, 256, 1, 2, 2)        # wrong upsampling kernel
    _, report = from_official(state, targets, "lidar")
    assert report.unfilled["lidar_encoder"] == ["levels.2.2.conv2.weight"]
    assert report.defaulted == ["lidar_dense_encoder.stages.0.1.num_batches_tracked"]
    assert [m[:2] for m in report.mismatched] == [("pts_neck.deblocks.2.0.weight", "lidar_dense_encoder.lateral.2.0.weight")]
    assert "levels.2.2.conv2.weight" in report.text(targets) and "unfilled" in report.summary(targets)


def test_cli_writes_pretrained_and_refuses_partial(paper, tmp_path, monkeypatch, capsys):
    config, modules, _ = paper
    monkeypatch.setattr(convert, "paper_preset_modules", lambda modality, experiment=None: (config, modules))
    src = tmp_path / "official.pth"
    state = official_state("lidar")
    torch.save({"meta": {"epoch": 12}, "state_dict": state}, src)
    out, report = tmp_path / "pretrained.pt", tmp_path / "report.txt"
    assert convert.main(["from-official", str(src), str(out), "--modality", "lidar", "--report", str(report)]) == 0
    payload = read_pretrained(out)
    assert set(payload["parts"]) == {"lidar_encoder", "lidar_dense_encoder", "projection"}
    assert "conv_input.0.weight -> stem.0.weight" in report.read_text()
    del state["pts_middle_encoder.conv_out.1.running_var"]
    torch.save({"state_dict": state}, src)
    capsys.readouterr()
    assert convert.main(["from-official", str(src), str(tmp_path / "x.pt"), "--modality", "lidar"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lidar_encoder" in err[0] and "neck_bn.running_var" in err[0]
    assert not (tmp_path / "x.pt").exists()


def test_cli_bad_file_is_one_line_rc2(tmp_path):
    bad = tmp_path / "official.pth"
    bad.write_bytes(b"not a checkpoint")
    res = subprocess.run([sys.executable, str(ROOT / "convert.py"), "from-official", str(bad), str(tmp_path / "o.pt")],
                         capture_output=True, text=True, cwd=ROOT, timeout=120, check=False)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ") and str(bad) in lines[0]


# ----- reliability round 3: refusals that would destroy or fake an export
def _small_lidar_state() -> dict[str, torch.Tensor]:
    """The official sparse encoder and render_conv only (2.9 M values; the dense stage alone has 20 M)."""
    from tests.unit.interop.official_keys import head_shapes, lidar_shapes, make_state

    return make_state(lidar_shapes() | head_shapes())


def test_cli_refuses_a_modality_whose_encoders_the_checkpoint_lacks(paper, tmp_path, monkeypatch, capsys):
    """A LiDAR checkpoint converted as --modality camera filled only the projection and exited 0."""
    config, modules, targets = paper
    monkeypatch.setattr(convert, "paper_preset_modules", lambda modality, experiment=None: (config, modules))
    src, out = tmp_path / "official.pth", tmp_path / "pretrained.pt"
    torch.save({"state_dict": _small_lidar_state()}, src)
    n_cam = len(targets["camera_encoder"])
    for extra in ([], ["--allow-partial"]):  # no flag writes an export without an encoder
        capsys.readouterr()
        assert convert.main(["from-official", str(src), str(out), "--modality", "camera", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {src}: no encoder part of --modality camera was filled "
                                                   f"(camera_encoder: 0 of {n_cam} keys; "), err
        assert "source keys unused); not an official UniPAD checkpoint of that modality" in err[0]
        assert not out.exists()
    # a LiDAR checkpoint without the dense stage: that encoder part is refused as lacking, unless --allow-partial
    capsys.readouterr()
    assert convert.main(["from-official", str(src), str(out), "--modality", "lidar"]) == 2
    n_dense = len(targets["lidar_dense_encoder"])
    assert f"part 'lidar_dense_encoder' lacks {n_dense} of its {n_dense} keys" in capsys.readouterr().err
    assert convert.main(["from-official", str(src), str(out), "--modality", "lidar", "--allow-partial"]) == 0
    assert set(read_pretrained(out)["parts"]) == {"lidar_encoder", "projection"}


def test_cli_refuses_output_equal_to_input_and_non_finite_tensors(tmp_path, capsys):
    src = tmp_path / "official.pth"
    state = _small_lidar_state()
    torch.save({"state_dict": state}, src)
    before = src.read_bytes()
    link = tmp_path / "link.pth"
    link.symlink_to(src)
    for out in (src, link, tmp_path / "." / "official.pth"):
        capsys.readouterr()
        assert convert.main(["from-official", str(src), str(out), "--modality", "lidar"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [(f"error: out={out}: the same file as the input {src}; expected another path (writing it "
                        "would replace the input)")], err
    assert convert.main(["from-official", str(src), str(tmp_path / "o.pt"), "--report", str(src)]) == 2
    assert src.read_bytes() == before
    key = min(state)
    state[key] = torch.full_like(state[key].float(), float("inf"))
    torch.save({"state_dict": state}, src)
    capsys.readouterr()
    assert convert.main(["from-official", str(src), str(tmp_path / "o.pt"), "--modality", "lidar"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {src}: non-finite weights (NaN/Inf) in ['{key}']; refusing to load them"], err
    assert not (tmp_path / "o.pt").exists()
