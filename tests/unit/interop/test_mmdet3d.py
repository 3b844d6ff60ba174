"""unipad LiDAR encoder -> mmdetection3d keys: SparseEncoder names and layout, what is left out, refusals."""
from __future__ import annotations

import pytest
import torch

import convert
from tests.unit.interop.official_keys import dense_shapes, lidar_shapes, official_state
from unipad.artifacts.export import write_export
from unipad.interop.mmdet3d import export_mmdet3d, lidar_encoder_to_mmdet3d
from unipad.interop.official import from_official, target_shapes


@pytest.fixture(scope="module")
def lidar():
    """(config, parts) of the paper preset's LiDAR encoder, filled from official-named test data."""
    config, modules = convert.paper_preset_modules("lidar")
    parts, _ = from_official(official_state("lidar", seed=3), target_shapes(modules), "lidar")
    return config, parts


def _prefixed(shapes: dict, prefix: str) -> dict:
    return {prefix + k[len("pts_middle_encoder."):]: v for k, v in shapes.items()}


def test_sparse_encoder_keys_shapes_and_round_trip(lidar):
    config, parts = lidar
    sd, skipped = lidar_encoder_to_mmdet3d(parts["lidar_encoder"], "sparse_encoder", "pts_middle_encoder.",
                                           config=config)
    want = {k: v for k, v in lidar_shapes().items() if ".conv_out." not in k}   # mmdet3d SparseEncoder names
    assert {k: tuple(v.shape) for k, v in sd.items()} == want
    assert sorted(s.split(":")[0] for s in skipped) == sorted(k for k in parts["lidar_encoder"]
                                                               if k.startswith(("neck.", "neck_bn.")))
    official = official_state("lidar", seed=3)
    assert all(torch.equal(v, official[k]) for k, v in sd.items())  # back to the very same tensors


def test_unipad_target_has_conv_out_and_dense_stage(lidar):
    config, parts = lidar
    sd, skipped = lidar_encoder_to_mmdet3d(parts["lidar_encoder"], "unipad", "pts_middle_encoder.",
                                           dense=parts["lidar_dense_encoder"], config=config)
    assert not skipped
    assert {k: tuple(v.shape) for k, v in sd.items()} == lidar_shapes() | dense_shapes()
    assert sd["pts_middle_encoder.conv_out.0.weight"][0, 0, 0, 9, 11] == parts["lidar_encoder"]["neck.0.weight"][11, 9]


def test_spconv2_layout_and_prefix(lidar):
    config, parts = lidar
    sd, _ = lidar_encoder_to_mmdet3d(parts["lidar_encoder"], prefix="middle_encoder.", sparse_layout="spconv2",
                                     config=config)
    w = parts["lidar_encoder"]["stem.0.weight"]
    assert torch.equal(sd["middle_encoder.conv_input.0.weight"], w)   # [C_out, kz, ky, kx, C_in] as ours
    assert set(sd) == set(_prefixed({k: 0 for k in lidar_shapes() if ".conv_out." not in k}, "middle_encoder."))


def test_refusals_name_the_key(lidar):
    config, parts = lidar
    multi = dict(parts["lidar_encoder"], **{"neck.1.weight": torch.zeros(256, 2, 2, 2, 64)})
    with pytest.raises(ValueError, match=r"neck\.1\.weight: a multi-scale neck .* trained with encoder\.neck_scales=1"):
        lidar_encoder_to_mmdet3d(multi, "unipad", config=config)
    coarse = {**config, "encoder": {**config["encoder"], "input_stride": [8, 8, 4]}}
    with pytest.raises(ValueError, match=r"encoder\.input_stride"):
        lidar_encoder_to_mmdet3d(parts["lidar_encoder"], config=coarse)


def test_export_file_and_cli(lidar, tmp_path, capsys):
    config, parts = lidar
    pre = write_export(tmp_path / "pretrained.pt", parts, config)
    out, _, meta = export_mmdet3d(pre, tmp_path / "mmdet3d.pth")
    ckpt = torch.load(out, map_location="cpu", weights_only=False)
    assert set(ckpt) == {"state_dict", "meta"} and meta["target"] == "sparse_encoder"
    mc = meta["middle_encoder_config"]
    assert mc["encoder_channels"] == ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128))
    assert mc["sparse_shape"] == [40, 1440, 1440] and mc["in_channels"] == 5
    assert convert.main(["to-mmdet3d", str(pre), str(tmp_path / "b.pth"), "--target", "unipad"]) == 0
    cam_only = write_export(tmp_path / "cam.pt", {"fpn": {"w": torch.zeros(1)}}, None)
    capsys.readouterr()
    assert convert.main(["to-mmdet3d", str(cam_only), str(tmp_path / "c.pth")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lidar_encoder" in err[0] and str(cam_only) in err[0]


def test_to_mmdet3d_refuses_to_overwrite_its_input(lidar, tmp_path, capsys):
    """`to-mmdet3d X X` replaced the unipad export with the mmdet3d file."""
    config, parts = lidar
    pre = write_export(tmp_path / "pretrained.pt", parts, config)
    before = pre.read_bytes()
    capsys.readouterr()
    assert convert.main(["to-mmdet3d", str(pre), str(pre)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [(f"error: out={pre}: the same file as the input {pre}; expected another path (writing it would "
                    "replace the input)")], err
    assert pre.read_bytes() == before and not list(tmp_path.glob(".*.tmp"))
