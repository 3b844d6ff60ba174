"""`preset=paper` equals the official UniPAD pre-training configs (uvtr_lidar_vs0.075_pretrain,
uvtr_cam_vs0.075_pretrain; fusion = the two sides together).

Each table row is (config key, official value). Where the project differs on purpose, the row sits in
DIFFERENCES with (key, our value, official value, why); the README's "preset=paper" section says the same.
A change to any of these values fails here: update the table only together with that section.
"""

from __future__ import annotations

import math

import pytest
from omegaconf import OmegaConf

from tests.conftest import compose_config
from unipad.app.config_checks import check_config

# Shared by every modality: grid, field, renderer, rays, optimisation frame.
COMMON = [
    ("grid.pc_range", [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]),
    ("grid.voxel_size", [0.6, 0.6, 1.6]),                # 180 x 180 x 5 unified volume
    ("neck.num_layers", 1), ("neck.kernel_size", 3), ("neck.out_channels", 32),  # render_conv: Conv3d k3 -> 32
    ("renderer._target_", "unipad.renderers.neus.NeuSRenderer"),
    ("renderer.field._target_", "unipad.fields.sdf_field.SDFField"),
    ("renderer.field.in_channels", 32),
    ("renderer.field.sdf_layers", 6), ("renderer.field.sdf_width", 16),  # SDFDecoder 5 blocks
    ("renderer.field.geo_feat_dim", 16),
    ("renderer.field.rgb_layers", 4), ("renderer.field.rgb_width", 16),  # RGBDecoder 3 blocks
    ("renderer.field.softplus_beta", 100.0),
    ("renderer.n_samples", 72), ("renderer.n_importance", 24), ("renderer.up_sample_steps", 1),
    ("renderer.base_variance", 64.0), ("renderer.single_jitter", True),
    ("renderer.near", 1.0), ("renderer.init_variance", 0.3),
    ("renderer.depth_mode", "normalized"),             # Σ w t / Σ w, clipped to the samples
    ("budget.rays_per_view", 512), ("budget.rays_per_frame", 3072),  # 6 x 512
    ("task.loss_weights.depth", 10.0),
    ("task.optimizer._target_", "torch.optim.AdamW"), ("task.optimizer.weight_decay", 0.01),
    ("trainer.max_epochs", 12), ("trainer.gradient_clip_val", 35.0),
    ("data.world.sweeps", 10),
]

LIDAR = [
    ("encoder.in_channels", 5),                        # x, y, z, intensity, sweep time lag
    ("encoder.input_stride", [8, 8, 8]),               # 0.075 x 0.075 x 0.2 m input voxels (checked below)
    ("encoder.channels", [16, 32, 64, 128]), ("encoder.blocks_per_stage", 2),
    ("encoder.out_channels", 256), ("encoder.bn_momentum", 0.01),
    ("mask.ratio", 0.8), ("mask.block_size", [8, 8, 8]),   # one unified voxel per block
    ("dense3d.in_channels", 256),
    ("dense3d.channels", [128, 256, 512]), ("dense3d.layers", [5, 5, 5]), ("dense3d.strides", [1, 2, 4]),
    ("dense3d.kernel", [1, 3, 3]), ("dense3d.cascade", False), ("dense3d.out_channels", 256),
    ("dense3d.bn_momentum", 0.01),
    ("neck.in_channels", 256),
    ("branches.lidar.zero_masked", False),
    ("rays.camera._target_", "unipad.rays.camera.DepthAwareRays"),  # camera rays through LiDAR points
    ("rays.camera.close_radius", 3.0), ("rays.camera.far_radius", 100.0),
    ("rays.camera.fill_pixels", False),
    ("task.loss_weights.rgb", 0.0),
    ("task.optimizer.lr", 2.0e-5),
    ("scheduler._target_", "unipad.tasks.schedules.one_cycle"),
    ("scheduler.max_lr", 2.0e-4), ("scheduler.pct_start", 0.4),          # cyclic (10, 1e-4), step_ratio_up 0.4
    ("scheduler.div_factor", 10.0), ("scheduler.final_div_factor", 1.0e4),
    ("data.batch_size", 4),
]

CAMERA = [
    ("encoder._target_", "unipad.encoders.camera_convnext.ConvNeXt"),
    ("encoder.depths", [3, 3, 27, 3]), ("encoder.dims", [96, 192, 384, 768]),  # ConvNeXt-S
    ("encoder.out_indices", [3]),                      # stage 4 only
    ("fpn.in_channels", [768]), ("fpn.out_channels", 256), ("fpn.num_outs", 1),
    ("view_transform._target_", "unipad.view_transforms.lss.LSSViewTransform"),
    ("view_transform.depth_bins", [1.0, 60.0, 0.5]),  # 118 bins
    ("view_transform.num_convs", 0),                   # no learnable volume convs in pre-training
    ("view_transform.out_channels", 256),
    ("view_transform.depth_net._target_", "unipad.view_transforms.aspp_depth.ASPPDepthNet"),
    ("view_transform.depth_net.aspp_mid_channels", 96),
    ("mask._target_", "unipad.masking.image_patches.ImagePatchMask"),
    ("mask.patch_size", 32), ("mask.ratio", 0.3),
    ("neck.in_channels", 256),
    ("rays._target_", "unipad.rays.camera.DepthAwareRays"),
    ("rays.close_radius", 3.0), ("rays.far_radius", 100.0),
    ("rays.fill_pixels", True),                        # pixel rays (RGB only) when a view has < 512 points
    ("task.loss_weights.rgb", 10.0), ("task.loss_weights.depth_net", 0.0),
    ("task.optimizer.lr", 2.0e-4), ("task.lr_mult", {"branches.camera.backbone": 0.1}),
    ("scheduler._target_", "unipad.tasks.schedules.warmup_cosine"),
    ("scheduler.warmup_steps", 500), ("scheduler.min_lr_ratio", 1.0e-3),
    ("data.world.image_size", [900, 1600]),            # full resolution, no resize
]

FUSION = [
    ("lidar_encoder.in_channels", 5), ("lidar_encoder.input_stride", [8, 8, 8]),
    ("lidar_encoder.channels", [16, 32, 64, 128]), ("lidar_encoder.blocks_per_stage", 2),
    ("lidar_encoder.out_channels", 256),
    ("lidar_dense.channels", [128, 256, 512]), ("lidar_dense.layers", [5, 5, 5]),
    ("lidar_dense.strides", [1, 2, 4]), ("lidar_dense.out_channels", 256),
    ("lidar_mask.ratio", 0.8), ("lidar_mask.block_size", [8, 8, 8]),
    ("encoder.depths", [3, 3, 27, 3]), ("encoder.out_indices", [3]),
    ("fpn.out_channels", 256), ("fpn.num_outs", 1),
    ("view_transform._target_", "unipad.view_transforms.lss.LSSViewTransform"),
    ("mask.patch_size", 32), ("mask.ratio", 0.3),
    ("neck.in_channels", 256),
]

# (key, official value, the official source it comes from): the render head and lift details of issue #32.
# Paths are relative to the official repository's projects/mmdet3d_plugin/models/ (configs: projects/configs/).
RENDER = [
    ("renderer.alpha", "cos", "dense_heads/render_utils/fields/sdf_field.py SDFField.get_alpha"),
    ("renderer.cos_at", "start", "render_utils/fields/sdf_field.py SDFField.forward (frustums.get_start_positions)"),
    ("renderer.depth_at", "start", "render_utils/renderers.py DepthRenderer (frustums.starts)"),
    ("renderer.depth_clip", "frame", ("render_utils/renderers.py DepthRenderer (clip to steps.min() / steps.max() of "
                                      "the bundle) with dense_heads/render_head.py RenderHead.forward (one bundle per frame)")),
]
LIFT = [
    ("view_transform.frustum_anchor", "corner", ("utils/uni3d_voxelpooldepth.py Uni3DVoxelPoolDepth.frustum "
                                                 "(arange(0, 1600, 32))")),
    ("view_transform.depth_net.context_from", "input_proj", ("detectors/uvtr_ssl.py UVTRSSL.input_proj, "
                                                             "DepthNet(out_channels, out_channels, depth_dim)")),
    ("view_transform.voxel_rounding", "trunc", ("utils/uni3d_voxelpooldepth.py Uni3DVoxelPoolDepth.coord_preparing "
                                                "(((p - pc_range[:3]) / voxel_size).int())")),
]
VOXEL_CAPS = [
    ("branches.lidar.max_points_per_voxel", 10, "unipad/uvtr_lidar_vs0.075_pretrain.py pts_voxel_layer max_num_points"),
    ("branches.lidar.max_voxels", [120000, 160000], "unipad/uvtr_lidar_vs0.075_pretrain.py pts_voxel_layer max_voxels"),
]
SOURCED = {"lidar": RENDER + VOXEL_CAPS, "camera": RENDER + LIFT, "fusion": RENDER + LIFT + VOXEL_CAPS}
# total frames per optimizer step = samples_per_gpu x GPUs (extra_tools/dist_train_ssl.sh: 4 GPUs)
EFFECTIVE_BATCH = {
    "lidar": (16, "unipad/uvtr_lidar_vs0.075_pretrain.py samples_per_gpu=4 x 4 GPUs"),
    "camera": (4, "unipad/uvtr_cam_vs0.075_pretrain.py samples_per_gpu=1 x 4 GPUs"),
    "fusion": (4, "as camera (the fusion model is fine-tuned from the two pre-trainings)"),
}

# (key, ours, official, why) — on purpose; the README's preset=paper section lists the same.
DIFFERENCES = {
    "lidar": [
        ("trainer.precision", "32-true", "fp16", ("fp32 by default (the maintainers' render head is fp32); "
                                                   "trainer.precision=bf16-mixed on a GPU")),
    ],
    "camera": [
        ("encoder.frozen_stages", 0, 1, ("same layers frozen (stem + stage 0): mmcls counts stages to freeze, "
                                         "ours names the last frozen stage")),
        ("data.batch_size", 4, 1, "official: 1 per GPU on 4 GPUs; ours is the total batch on one device"),
        ("trainer.precision", "32-true", "fp16", "as lidar"),
    ],
    "fusion": [
        ("encoder.frozen_stages", 0, 1, "as camera"),
    ],
}

TABLES = {"lidar": LIDAR, "camera": CAMERA, "fusion": FUSION}


# the official camera init (uvtr_cam_vs0.1_pretrain.py): a SparK self-supervised ImageNet-1k ConvNeXt-S file, which
# the 0.1 x backbone lr and the frozen stem assume (a random frozen stem is refused: test below)
OFFICIAL_INIT = ["encoder.init=file", "encoder.weights=convnextS_1kpretrained_official_style.pth"]


def _cfg(tmp_path, modality: str, *extra: str, task: str = "pretrain", init: bool = True):
    # the official schedule is the paper experiment's (preset=paper with the plain recipe is refused at start)
    official = OFFICIAL_INIT if init and modality != "lidar" else []
    cfg = compose_config([f"experiment=paper_{task}_{modality}", *official, *extra], run_dir=tmp_path)
    OmegaConf.resolve(cfg)
    return cfg


def _get(cfg, key: str):
    value = OmegaConf.select(cfg, key, default="__absent__")
    assert value != "__absent__", f"{key} is not in the composed config"
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def _equal(got, want) -> bool:
    if isinstance(want, float) or isinstance(got, float):
        return isinstance(got, (int, float)) and math.isclose(got, want, rel_tol=1e-6)
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(_equal(g, w) for g, w in zip(got, want))
    return got == want


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_paper_preset_equals_the_official_config(modality, tmp_path):
    cfg = _cfg(tmp_path, modality)
    bad = [f"{k}={_get(cfg, k)!r} (official {v!r})" for k, v in COMMON + TABLES[modality]
           if not _equal(_get(cfg, k), v)]
    assert not bad, f"preset=paper, modality={modality} differs from the official config: " + "; ".join(bad)
    for key, want, source in SOURCED[modality]:
        assert _equal(_get(cfg, key), want), f"{key}={_get(cfg, key)!r}: official {want!r} ({source})"
    want, source = EFFECTIVE_BATCH[modality]
    got = cfg.data.batch_size * cfg.trainer.devices * cfg.trainer.get("accumulate_grad_batches", 1)
    assert got == want, f"effective batch {got} (data.batch_size x trainer.devices x accumulation): official {want} ({source})"


def test_cpu_defaults_keep_the_project_choices(tmp_path):
    """The official render / lift details are opt-in outside preset=paper (other studies use these defaults)."""
    cfg = compose_config(["task=pretrain", "modality=fusion"], run_dir=tmp_path)
    got = [_get(cfg, k) for k, _, _ in RENDER + LIFT] + [cfg.trainer.get("accumulate_grad_batches", 1)]
    assert got == ["sdf_diff", "mid", "mid", "ray", "centre", "reduce", "floor", 1]


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_paper_preset_differs_only_where_named(modality, tmp_path):
    cfg = _cfg(tmp_path, modality)
    for key, ours, official, why in DIFFERENCES[modality]:
        assert _equal(_get(cfg, key), ours), f"{key}: expected our named value {ours!r} (official {official!r}: {why})"


@pytest.mark.parametrize("modality", ["camera", "fusion"])
def test_paper_camera_init_is_stated_and_a_random_frozen_stem_refused(modality, tmp_path):
    cfg = _cfg(tmp_path, modality)
    assert cfg.encoder.init == "file" and cfg.task.lr_mult["branches.camera.backbone"] == 0.1
    check_config(cfg)
    random = _cfg(tmp_path, modality, init=False)
    assert random.task.lr_mult["branches.camera.backbone"] == 1.0  # random weights train at the full rate
    with pytest.raises(ValueError, match=r"encoder.frozen_stages=0 freezes the stem and stages 0..0 at their random"):
        check_config(random)
    check_config(_cfg(tmp_path, modality, "allow_frozen_random_init=true", init=False))  # forced
    check_config(_cfg(tmp_path, modality, "pretrained=RUN/pretrained.pt", task="detection", init=False))


def test_paper_input_voxels_and_warmup_ratio(tmp_path):
    lidar = _cfg(tmp_path, "lidar")
    input_voxel = [v / s for v, s in zip(lidar.grid.voxel_size, lidar.encoder.input_stride)]
    assert all(math.isclose(a, b) for a, b in zip(input_voxel, [0.075, 0.075, 0.2]))  # 1440 x 1440 x 40
    camera = _cfg(tmp_path, "camera")
    assert math.isclose(camera.scheduler.warmup_ratio, 1 / 3, rel_tol=1e-5)
    # a 1600 x 928 (padded) image at stride 32 gives the official 50 x 29 frustum cells of 118 depth bins
    lo, hi, step = camera.view_transform.depth_bins
    assert round((hi - lo) / step) == 118


def test_paper_camera_finetune_adds_volume_convs_and_depth_loss(tmp_path):
    cfg = _cfg(tmp_path, "camera", task="detection")
    assert cfg.view_transform.num_convs == 3 and cfg.task.loss_weights.depth_net == 1.0


def test_paper_lidar_augmentation_on_nuscenes(tmp_path):
    cfg = _cfg(tmp_path, "lidar", "data=nuscenes")
    (aug,) = [t for t in cfg.data.train_transforms if t is not None and t._target_.endswith("GlobalRotScaleFlip")]
    assert list(aug.rot_range) == [-0.3925, 0.3925] and list(aug.scale_range) == [0.95, 1.05]


# The official UVTR-DN fine-tune (UVTRDNHead, HungarianAssigner3D, NMSFreeIoUCoder; UVTR-L schedule): every
# experiment=paper_detection_* uses this head.
UVTR_HEAD = [
    ("head._target_", "unipad.heads.uvtr_head.UVTRHead"), ("head.num_queries", 900), ("head.num_layers", 6),
    ("head.num_heads", 8), ("head.embed_dims", 256), ("head.ffn_channels", 512), ("head.dropout", 0.1),
    ("head.attn_dropout", None), ("head.num_reg_fcs", 2),
    ("head.code_weights", [2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]),
    ("head.loss_weights", {"cls": 2.0, "bbox": 0.25, "iou": 0.5}), ("head.focal_alpha", 0.25),
    ("head.focal_gamma", 2.0), ("head.dn_groups", 10), ("head.dn_noise_scale", 1.0), ("head.dn_split", 0.75),
    ("head.dn_weight", 1.0), ("head.iou_score_power", 0.5), ("head.max_boxes", 300),
    ("head.post_center_range", [-61.2, -61.2, -10.0, 61.2, 61.2, 10.0]),
    ("head.assigner.cls_weight", 2.0), ("head.assigner.reg_weight", 0.25), ("neck.out_channels", 256),
]
UVTR_LIDAR = [("task.optimizer.lr", 1e-4), ("scheduler.max_lr", 1e-3), ("trainer.gradient_clip_val", 10.0),
              ("trainer.max_epochs", 20), ("neck.num_layers", 3)]
# final_uvtr_fusion_vs0.075_finetune.py: AdamW lr 4e-5, cyclic (10, 1e-4) 40 % up, grad clip 35, 20 epochs
UVTR_FUSION = [("task.optimizer.lr", 4e-5), ("scheduler.max_lr", 4e-4), ("scheduler.div_factor", 10.0),
               ("scheduler.final_div_factor", 1e4), ("scheduler.pct_start", 0.4), ("trainer.gradient_clip_val", 35.0),
               ("trainer.max_epochs", 20)]


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_paper_detection_is_the_official_uvtr_fine_tune(tmp_path, modality):
    cfg = _cfg(tmp_path, modality, task="detection")
    for key, want in UVTR_HEAD + {"lidar": UVTR_LIDAR, "fusion": UVTR_FUSION}.get(modality, []):
        got = _get(cfg, key)
        if isinstance(want, dict):
            assert got == want, key
        else:
            assert _equal(got, want) or got == want, f"{key}: {got!r}, official {want!r}"


def test_paper_fusion_fine_tune_trains_every_pretrained_part_at_a_tenth(tmp_path):
    """final_uvtr_fusion_vs0.075_finetune.py's paramwise custom_keys: the camera backbone, neck, view transform
    (input_proj, depth_net inside) and the LiDAR encoder, 3D backbone and neck at 0.1 x from the merged detectors;
    the projection and the head at 1 x; a random part (pretrained=null) keeps 1 x."""
    want = {"branches.camera.backbone", "branches.camera.fpn", "branches.camera.view_transform",
            "branches.lidar.encoder", "branches.lidar.dense"}
    cfg = _cfg(tmp_path, "fusion", "pretrained=merged.pt", "pretrained_parts=all", task="detection")
    mult = dict(cfg.task.lr_mult)
    assert set(mult) == want and all(v == 0.1 for v in mult.values())
    assert cfg.scheduler._target_.endswith("one_cycle") and cfg.pretrained_parts == "all"
    scratch = _cfg(tmp_path, "fusion", task="detection", init=False)
    assert all(v == 1.0 for v in dict(scratch.task.lr_mult).values())
    # each prefix names real weights: tests/unit/tasks/test_handoff.py builds a fusion detector with these multipliers


def test_paper_preset_can_swap_the_renderer(tmp_path):
    """The official NeuS settings are their own renderer option (neus_official): renderer=volsdf on a paper_*
    experiment gets VolSDF without NeuS-only keys merged into it (the renderer ablation, paper Table 12)."""
    cfg = _cfg(tmp_path, "lidar", "renderer=volsdf")
    assert cfg.renderer._target_.endswith("VolSDFRenderer") and "cos_at" not in cfg.renderer
    check_config(cfg)
