"""`experiment=paper_abl_*` equals the official ablation configs (the paper's Tables 3, 5, 8-16 pipeline).

Every row is (config key, official value, the official file and key it comes from); configs are relative to the
official repository's projects/configs/, models to projects/mmdet3d_plugin/models/. Where the project differs on
purpose the row sits in DIFFERENCES with the reason; docs/configs.md ("The ablation pipeline") says the same.
The last tests build the composed camera experiments at preset=test sizes and run a training step.
"""
from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from tests.conftest import compose_config
from tests.unit.data.test_transforms import rig_sample
from tests.unit.test_paper_preset import _equal, _get
from unipad.artifacts.export import export_pretrained
from unipad.data.collate import collate_frames
from unipad.encoders.fpn import FPN
from unipad.encoders.fpn_extra_convs import FPNExtraConvs
from unipad.geometry import VolumeGrid
from unipad.view_transforms.uvtr_official import UVTROfficialViewTransform

PRE = "unipad/uvtr_cam_vs0.1_pretrain.py"
FT = "unipad_abl/abl_uvtr_cam_vs0.1_finetune.py"
INIT = ["encoder.init=file", "encoder.weights=convnextS_1kpretrained_official_style.pth"]

# the vs0.1 camera pipeline, shared by its pre-training and fine-tune
VS01 = [
    ("grid.pc_range", [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0], "point_cloud_range"),
    ("grid.voxel_size", [0.8, 0.8, 1.6], "unified_voxel_size"),
    ("encoder.depths", [3, 3, 27, 3], "img_backbone arch=small"), ("encoder.out_indices", [0, 1, 2, 3], "img_backbone out_indices"),
    ("fpn._target_", "unipad.encoders.fpn_extra_convs.FPNExtraConvs", "img_neck FPN add_extra_convs=on_output"),
    ("fpn.in_channels", [96, 192, 384, 768], "img_neck in_channels"), ("fpn.out_channels", 128, "img_neck out_channels"),
    ("fpn.start_level", 1, "img_neck start_level"), ("fpn.num_outs", 4, "img_neck num_outs"),
    ("fpn.relu_before_extra_convs", True, "img_neck relu_before_extra_convs"),
    ("view_transform._target_", "unipad.view_transforms.uvtr_official.UVTROfficialViewTransform",
     "view_cfg Uni3DViewTrans, depth_head SimpleDepth (detectors/uvtr_ssl.py: input_proj + 1x1 depth_net)"),
    ("view_transform.depth_bins", [0.0, 64.0, 1.0], "frustum_range [.., 0.0, .., 64.0], frustum_size [.., 1.0]"),
    ("view_transform.levels", None, "Uni3DViewTrans.feat_sampling: every FPN level, summed"),
    ("view_transform.out_channels", 128, "RenderHead in_channels / view_cfg embed_dim"),
    ("view_transform.sampling_geometry", "official",
     "utils/uni3d_viewtrans.py Uni3DViewTrans: voxel min corners, padded img_shape, align_corners=True"),
    ("task.optimizer.lr", 2.0e-4, "optimizer lr"), ("task.optimizer.weight_decay", 0.01, "optimizer weight_decay"),
    ("task.lr_mult", {"branches.camera.backbone": 0.1}, "paramwise_cfg img_backbone lr_mult"),
    ("scheduler.warmup_steps", 500, "lr_config warmup_iters"), ("scheduler.min_lr_ratio", 1.0e-3, "lr_config min_lr_ratio"),
    ("trainer.max_epochs", 12, "total_epochs"), ("trainer.gradient_clip_val", 35.0, "optimizer_config grad_clip"),
    ("data.world.image_size", [900, 1600], "no Resize in the pipeline"),
]
PRETRAIN = [
    ("view_transform.num_convs", 0, f"{PRE} view_cfg num_convs"),
    ("neck.in_channels", 128, f"{PRE} RenderHead in_channels"), ("neck.out_channels", 32, f"{PRE} render_conv_cfg"),
    ("rays.far_radius", 50.0, f"{PRE} ray_sampler_cfg far_radius"), ("rays.close_radius", 3.0, f"{PRE} close_radius"),
    ("rays.fill_pixels", True, f"{PRE} merged_nsample=512, pixel_interval=4"),
    ("budget.rays_per_view", 512, f"{PRE} point_nsample"),
    ("mask.ratio", 0.3, f"{PRE} mae_cfg mask_ratio"), ("mask.patch_size", 32, f"{PRE} mae_cfg downsample_scale"),
    ("task.loss_weights.depth", 10.0, f"{PRE} loss_cfg depth_loss"), ("task.loss_weights.rgb", 10.0, f"{PRE} rgb_loss"),
    ("renderer.n_samples", 72, f"{PRE} sampler_cfg num_samples"), ("renderer.n_importance", 24, f"{PRE} num_samples_importance"),
    ("renderer.field.sdf_layers", 6, f"{PRE} sdf_decoder_cfg n_blocks=5"), ("renderer.field.rgb_layers", 4, f"{PRE} n_blocks=3"),
]
DETECTION = [
    ("view_transform.num_convs", 3, f"{FT} view_cfg num_convs"),
    ("head._target_", "unipad.heads.uvtr_head.UVTRHead", f"{FT} pts_bbox_head UVTRHead"),
    ("head.volume_channels", 128, f"{FT} pts_bbox_head in_channels"), ("head.embed_dims", 128, f"{FT} embed_dims"),
    ("head.num_queries", 900, f"{FT} num_query"), ("head.num_layers", 6, f"{FT} decoder num_layers"),
    ("head.num_heads", 8, f"{FT} MultiheadAttention num_heads"), ("head.ffn_channels", 512, f"{FT} feedforward_channels"),
    ("head.dropout", 0.1, f"{FT} dropout / ffn_drop"),
    ("head.dn_groups", 0, f"{FT} UVTRHead (UVTRDNHead's denoising queries absent)"),
    ("head.loss_weights", {"cls": 2.0, "bbox": 0.25, "iou": 0.0}, f"{FT} loss_cls 2, loss_bbox 0.25, loss_iou GIoU 0"),
    ("head.code_weights", [1.0] * 10, f"{FT} code_weights"),
    ("head.assigner.cls_weight", 2.0, f"{FT} assigner cls_cost"), ("head.assigner.reg_weight", 0.25, f"{FT} reg_cost"),
    ("head.focal_alpha", 0.25, f"{FT} FocalLoss alpha"), ("head.focal_gamma", 2.0, f"{FT} FocalLoss gamma"),
    ("head.iou_score_power", 0.0, f"{FT} bbox_coder NMSFreeCoder (class score only)"),
    ("head.max_boxes", 300, f"{FT} bbox_coder max_num"),
    ("head.post_center_range", [-61.2, -61.2, -10.0, 61.2, 61.2, 10.0], f"{FT} post_center_range"),
    ("data.label_fraction", 0.5, f"{FT} train load_interval=2"),
    ("task.loss_weights.depth_net", 0.0, f"{FT} Uni3DViewTrans has no depth loss"),
    ("branches.camera.grid_mask.prob", 0.7, f"{FT} use_grid_mask=True"),
    ("augment.photometric._target_", "unipad.data.transforms.PhotoMetricDistortion", f"{FT} PhotoMetricDistortionMultiViewImage"),
    ("augment.lidar.rot_range", [-0.3925, 0.3925], f"{FT} UnifiedRotScaleTransFlip rot_range"),
    ("augment.lidar.scale_range", [0.95, 1.05], f"{FT} scale_ratio_range"),
    ("augment.lidar.flip_x_prob", 0.0, f"{FT} flip ratios left at their default 0"),
    ("augment.lidar.flip_y_prob", 0.0, f"{FT} flip ratios left at their default 0"),
]
LIDAR = [
    ("data.label_fraction", 0.2, "unipad_abl/abl_uvtr_lidar_vs0.075_finetune.py load_interval=5"),
    ("data.cbgs", False, "abl_uvtr_lidar_vs0.075_finetune.py: the plain dataset (final: CBGSDataset)"),
    ("trainer.max_epochs", 20, "abl_uvtr_lidar_vs0.075_finetune.py runner max_epochs"),
    ("task.optimizer.lr", 1.0e-4, "abl_uvtr_lidar_vs0.075_finetune.py optimizer lr"),
    ("augment.lidar.rot_range", [-0.785, 0.785], "abl_uvtr_lidar_vs0.075_finetune.py rot_range 0.3925 x 2"),
    ("grid.pc_range", [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0], "abl_uvtr_lidar_vs0.075_finetune.py point_cloud_range"),
]
FUSION = [
    ("data.label_fraction", 0.2, "unipad_abl/abl_uvtr_fusion_vs0.075_finetune.py load_interval=5"),
    ("trainer.max_epochs", 12, "abl_uvtr_fusion_vs0.075_finetune.py runner max_epochs"),
    ("grid.pc_range", [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0], "abl_uvtr_fusion_vs0.075_finetune.py point_cloud_range"),
]
# keys the official ablation config has no counterpart of (absent from the composed config)
ABSENT = {"detection_lidar": [("augment.object_paste", "abl_uvtr_lidar_vs0.075_finetune.py: no UnifiedObjectSample")],
          "detection_fusion": [("augment.object_paste", "abl_uvtr_fusion_vs0.075_finetune.py: no UnifiedObjectSample")]}
TABLES = {"pretrain_camera": VS01 + PRETRAIN, "detection_camera": VS01 + DETECTION,
          "detection_lidar": LIDAR, "detection_fusion": FUSION}

# (key, ours, official, why): on purpose
DIFFERENCES = [
    ("trainer.precision", "32-true", "fp16 (render head too: fp16_enabled=True)", "fp32 default; bf16-mixed on a GPU"),
    ("encoder.frozen_stages", 0, 1, "the same layers: ours names the last frozen stage"),
    ("data.batch_size", 4, "1 per GPU x 4 GPUs", "ours is the total batch on one device"),
]


def _cfg(tmp_path, name: str, *extra: str):
    cfg = compose_config([f"experiment=paper_abl_{name}", *(INIT if "lidar" not in name else []), *extra],
                         run_dir=tmp_path)
    OmegaConf.resolve(cfg)
    return cfg


@pytest.mark.parametrize("name", list(TABLES))
def test_paper_abl_equals_the_official_ablation_config(name, tmp_path):
    cfg = _cfg(tmp_path, name)
    bad = [f"{k}={_get(cfg, k)!r}: official {v!r} ({src})" for k, v, src in TABLES[name]
           if not (_get(cfg, k) == v if isinstance(v, dict) or v is None else _equal(_get(cfg, k), v))]
    assert not bad, f"experiment=paper_abl_{name}: " + "; ".join(bad)
    for key, src in ABSENT.get(name, []):
        assert OmegaConf.select(cfg, key) is None, f"{key}: official none ({src})"
    if "camera" in name:
        assert VolumeGrid(cfg.grid.pc_range, cfg.grid.voxel_size).shape_zyx == (5, 128, 128)  # unified_voxel_shape
        for key, ours, official, why in DIFFERENCES:
            assert _equal(_get(cfg, key), ours), f"{key}: our named value {ours!r} (official {official!r}: {why})"


def test_fpn_extra_level_is_a_conv_on_the_last_output():
    """mmdet add_extra_convs='on_output': the used levels are the plain FPN's; extra 1 = conv(out[-1]) without a
    ReLU, extra 2 = conv(relu(extra 1)); shapes ceil-halve (the official 4 levels at strides 8, 16, 32, 64)."""
    torch.manual_seed(0)
    feats = [torch.randn(2, c, s, s + 1) for c, s in ((3, 16), (4, 8), (5, 4), (6, 2))]
    fpn = FPNExtraConvs([3, 4, 5, 6], out_channels=7, num_outs=5, start_level=1)
    plain = FPN([3, 4, 5, 6], out_channels=7, num_outs=3, start_level=1)
    plain.load_state_dict({k: v for k, v in fpn.state_dict().items() if not k.startswith(("fpn_convs.3", "fpn_convs.4"))})
    outs = fpn(feats)
    assert [tuple(o.shape[-2:]) for o in outs] == [(8, 9), (4, 5), (2, 3), (1, 2), (1, 1)]
    for got, want in zip(outs[:3], plain(feats)):
        torch.testing.assert_close(got, want)
    torch.testing.assert_close(outs[3], fpn.fpn_convs[3](outs[2]))
    torch.testing.assert_close(outs[4], fpn.fpn_convs[4](torch.relu(outs[3])))
    assert sorted(k for k in fpn.state_dict() if k.startswith("fpn_convs.3")) == ["fpn_convs.3.bias", "fpn_convs.3.weight"]
    with pytest.raises(ValueError, match="fpn.num_outs=3: expected more than the 3 levels"):
        FPNExtraConvs([3, 4, 5, 6], out_channels=7, num_outs=3, start_level=1)


def test_simple_depth_reads_the_projected_feature():
    """The official SimpleDepth is a 1x1 conv on input_proj's output: with a constant projection (zero weights,
    bias b) the depth logits are the same at every pixel and the volume has the projection's width."""
    grid = VolumeGrid([-4.0, -4.0, -1.0, 4.0, 4.0, 1.0], [1.0, 1.0, 1.0])
    vt = UVTROfficialViewTransform(grid, in_channels=5, out_channels=3, depth_bins=[0.0, 8.0, 1.0])
    with torch.no_grad():
        vt.level_proj.weight.zero_()
        vt.level_proj.bias.copy_(torch.tensor([1.0, -2.0, 0.5]))
    assert vt.depth_net.in_channels == 3 and vt.depth_net.kernel_size == (1, 1)
    cam = torch.eye(4)
    cam[:3, :3] = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # looks along +x
    k = torch.tensor([[4.0, 0.0, 4.0, 0.0], [0.0, 4.0, 4.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    lidar2img = (k @ cam)[None, None]
    feats = [torch.randn(1, 1, 5, 8, 8), torch.randn(1, 1, 5, 4, 4)]
    out = vt(feats, lidar2img, (8, 8))
    assert out.volume.shape == (1, 3, 2, 8, 8) and out.depth_bins.numel() == 8
    logits = out.depth_logits[0, 0]
    torch.testing.assert_close(logits, logits[:, :1, :1].expand_as(logits))
    seen = out.volume[0].abs().sum(0) > 0
    assert seen.any()
    ratio = out.volume[0][:, seen] / out.volume[0, 0][seen]  # every seen voxel carries b times a depth weight
    torch.testing.assert_close(ratio, torch.tensor([1.0, -2.0, 0.5])[:, None].expand_as(ratio))


TINY = ["preset=test", "encoder=convnext_pico", "encoder.frozen_stages=-1", "grid.pc_range=[-16,-16,-3,16,16,3]",
        "grid.voxel_size=[2.0,2.0,1.5]", "fpn.out_channels=8"]


def test_the_ablation_camera_experiments_build_and_train_a_step(tmp_path, one_thread):
    """paper_abl_pretrain_camera and paper_abl_detection_camera at preset=test sizes: one training step each
    (render losses; the query head without denoising or IoU terms), and the pre-training's export loads into the
    fine-tune strictly (the same neck and lift; only the fine-tune's volume convs are new)."""
    pre = compose_config(["experiment=paper_abl_pretrain_camera", *TINY], run_dir=tmp_path / "pre")
    det = compose_config(["experiment=paper_abl_detection_camera", *TINY, "neck.out_channels=8", "head.embed_dims=16"],
                         run_dir=tmp_path / "det")
    batch = collate_frames([rig_sample()])  # the synthetic rig's 6 cameras at 32 x 56 px, points in view, 2 boxes
    task = instantiate(pre.task, run_config=None)
    vt = task.branches["camera"].view_transform
    assert isinstance(vt, UVTROfficialViewTransform) and len(task.branches["camera"].fpn.fpn_convs) == 4
    assert vt.sampling_geometry == "official"  # Uni3DViewTrans's (utils/uni3d_viewtrans.py), trained through below
    task.train()
    total, terms, *_ = task.shared_step(batch, "train", 0)
    assert torch.isfinite(total) and {"depth", "rgb"} <= set(terms)
    total.backward()
    assert vt.level_proj.weight.grad is not None and vt.depth_net.weight.grad is not None
    parts = {k: v for k, v in task.export_modules().items() if k not in ("projection", "renderer")}
    export = export_pretrained(tmp_path / "pretrained.pt", parts, config={})
    task = instantiate(det.task, pretrained=str(export))
    assert sorted(task.loaded_parts) == ["camera_encoder", "fpn", "view_transform"]
    torch.testing.assert_close(task.branches["camera"].view_transform.level_proj.weight, vt.level_proj.weight)
    task.train()
    total, terms, *_ = task.shared_step(batch)
    assert torch.isfinite(total) and {"cls", "bbox"} <= set(terms)
    assert not {t for t in terms if t.startswith(("dn_", "iou"))}, sorted(terms)
