"""The composed camera configs: the paper preset equals the official camera recipe; fine-tuning adds its convs."""
import pytest
import torch
from hydra.utils import instantiate

from tests.conftest import compose_config
from unipad.view_transforms.aspp_depth import ASPPDepthNet
from unipad.view_transforms.lss import LSSViewTransform

VIEW_TRANSFORMS = ["uvtr", "bevdet", "bevdepth", "bevformer", "lss_aspp"]


def _camera_side(cfg):
    return cfg.encoder, cfg.fpn, cfg.view_transform, cfg.mask


@pytest.mark.parametrize("modality", ["camera", "fusion"])
def test_paper_preset_builds_the_official_lifting(modality):
    """The values are checked in tests/unit/test_paper_preset.py; here the built modules."""
    cfg = compose_config(["preset=paper", f"modality={modality}"])
    _, _, vt, _ = _camera_side(cfg)
    built = instantiate(vt)
    assert isinstance(built, LSSViewTransform) and isinstance(built.depth_net, ASPPDepthNet)
    assert built.bins.numel() == 118 and built.depth_net.context_channels == 256
    assert list(vt.depth_net.rates) == [1, 6, 12, 18] and vt.level == 0


def test_the_uvtr_variant_stays_one_override_away_at_the_paper_preset():
    cfg = compose_config(["preset=paper", "modality=camera", "fpn=default", "view_transform=uvtr"])
    assert list(cfg.encoder.out_indices) == [0, 1, 2, 3] and cfg.fpn.num_outs == 4
    # uvtr samples every FPN level it is given, so it also runs on the one-output neck
    assert compose_config(["preset=paper", "modality=camera", "view_transform=uvtr"]).view_transform.levels is None


@pytest.mark.parametrize(
    "modality,view_transform", [("camera", vt) for vt in VIEW_TRANSFORMS] + [("fusion", "lss_aspp")]
)
def test_detection_adds_three_volume_convs_that_a_hand_off_may_lack(modality, view_transform):
    pre = compose_config(["preset=test", f"modality={modality}", f"view_transform={view_transform}"])
    det = compose_config(["preset=test", "task=detection", f"modality={modality}", f"view_transform={view_transform}"])
    assert det.view_transform.num_convs == 3
    if modality == "camera":  # the official fine-tune supervises the depth net
        assert det.task.loss_weights.depth_net == 1.0
    torch.manual_seed(0)
    vt_pre, vt_det = instantiate(pre.view_transform), instantiate(det.view_transform)
    new = set(vt_det.state_dict()) - set(vt_pre.state_dict())
    assert len([k for k in new if k.endswith(".weight") and vt_det.state_dict()[k].dim() == 5]) == 3  # 3 Conv3d
    assert new == {k for k in vt_det.state_dict() if k.startswith(vt_det.handoff_optional_prefixes)}


@pytest.mark.parametrize("preset,view_transform,fpn_outs", [("cpu", "lss.LSSViewTransform", 3),
                                                            ("paper", "lss.LSSViewTransform", 1),
                                                            ("test", "lss.LSSViewTransform", 3)])
def test_each_preset_picks_its_measured_camera_default(preset, view_transform, fpn_outs):
    """cpu and test (the same architecture, smaller): LSS lifting the stride-8 output of the FPN over stages 2-4
    (on 192 x 352 images at cpu, the lift reaches >= 95 % of the in-view voxels to 32 m, docs/benchmarks.md "Lift
    coverage"); paper: the official stage 4, chosen by the paper experiment (a preset sets sizes only)."""
    extra = ["experiment=paper_pretrain_camera"] if preset == "paper" else ["modality=camera"]
    cfg = compose_config([f"preset={preset}", *extra])
    assert cfg.view_transform._target_ == f"unipad.view_transforms.{view_transform}"
    assert cfg.fpn.num_outs == fpn_outs and cfg.view_transform.get("level", 0) == 0
    assert list(cfg.encoder.out_indices) == {"cpu": [1, 2, 3], "paper": [3], "test": [1, 2, 3]}[preset]
    if preset == "cpu":
        assert list(cfg.data.world.image_size) == [192, 352]
        lidar = compose_config(["preset=cpu", "modality=lidar"])
        assert list(lidar.data.world.image_size) == [96, 176]  # LiDAR runs keep their calibrations (rays)
