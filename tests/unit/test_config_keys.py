"""Which config files a run composes, and which keys more than one of them sets (docs/configs.md).

A run composes its component groups (one file per swappable part), the files of one preset folder
(conf/preset/<preset>/: sizes only) and one experiment (conf/experiment/: every value of the recipe). A key set by
two of those files is allowed only by ``ALLOWED`` below.
"""
from __future__ import annotations

import functools

import pytest
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from tests.conftest import CONF

PAIRS = ["pretrain_lidar", "pretrain_camera", "pretrain_fusion", "detection_lidar", "detection_camera",
         "detection_fusion", "segmentation_lidar"]
# every experiment (plain ones through their task and modality), the query head, at every preset
RUNS = ([[f"task={p.split('_')[0]}", f"modality={p.split('_')[1]}"] for p in PAIRS]
        + [[f"experiment=paper_{p}"] for p in PAIRS]
        + [[f"experiment=paper_abl_{p}"] for p in ("pretrain_camera", "detection_camera", "detection_lidar",
                                                    "detection_fusion")]
        + [["experiment=segmentation_lidar_spunet"], ["experiment=paper_segmentation_lidar_spunet"],
           ["experiment=paper_pretrain_lidar_spunet"]]
        + [["experiment=pretrain2d_spark"], ["experiment=pretrain2d_semantic"]]
        + [["task=detection", f"modality={m}", "head=uvtr"] for m in ("lidar", "camera", "fusion")])
PRESETS = ["test", "cpu", "paper"]

# Keys more than one composed file may set, as (key prefix, why). Anything else set twice fails the test.
ALLOWED_SIZES = "preset/"  # a preset file shrinks (or grows) a size its component or train.yaml declares
ALLOWED = {
    # a variant file extends its base in the same group (its defaults list names the base)
    "renderer.": "renderer/neus_official over neus",
    "view_transform.frustum_anchor": "view_transform/lss_aspp_official over lss_aspp",
    "view_transform.voxel_rounding": "view_transform/lss_aspp_official over lss_aspp",
    "view_transform.sampling_geometry": "experiment/paper_abl_*_camera: the official Uni3DViewTrans geometry",
    "view_transform.depth_net.context_from": "view_transform/lss_aspp_official over lss_aspp",
    "rays.fill_pixels": "rays/depth_aware_rgb over depth_aware",
    "recipe.": "experiment/paper_<recipe> over its base <recipe>",
    # a modality wires its parts together (the projection reads the branch's volume, fusion sums two volumes)
    "neck.in_channels": "modality/* sets what the projection reads",
    "lidar_dense.in_channels": "modality/fusion", "lidar_dense.out_channels": "modality/fusion",
    "lidar_mask.block_size": "modality/fusion", "data.load_images": "modality/lidar: calibrations only",
    "encoder.out_indices": "fpn/* picks the backbone stages it reads; the 2D stage reads all four",
    # the recipe switches a component's part off or on (fine-tunes: no mask, no render panels, their own export)
    "branches.lidar.mask": "fine-tune recipes", "branches.camera.mask": "fine-tune recipes",
    "branches.camera.grid_mask": "camera detection recipes", "callbacks.render_maps": "fine-tune recipes",
    "callbacks.export.filename": "fine-tune recipes", "optimized_metric": "each task's metric",
    # the recipe's value of a component knob (the component keeps its documented default)
    "scheduler.": "schedule of the recipe", "trainer.": "epochs, clip, accumulation of the paper recipes",
    "task.optimizer.lr": "experiment/paper_<recipe> over its base", "neck.": "fine-tune projection depth / width",
    "view_transform.num_convs": "fine-tune 3D convs", "task.loss_weights.depth_net": "camera detection",
    "data.cbgs": "paper LiDAR detection", "data.point_range": "segmentation", "encoder.frozen_stages": "paper camera",
    "callbacks.effective_batch.expected": "paper LiDAR pre-training",
    "data.world.image_size": "preset/cpu/camera|fusion: camera runs' images over the data file's (LiDAR runs')",
    "branches.lidar.max_": "preset/paper/*: the official voxel caps over the modality's null",
    # the vs0.1 ablation pipeline over the final configs (experiment/paper_abl_* over paper_*)
    "grid.": "experiment/paper_abl_*: the vs0.1 volume (±51.2 m, 0.8 m)",
    "fpn.out_channels": "experiment/paper_abl_*: the vs0.1 neck's 128",
    "head.": "experiment/paper_abl_detection_camera: the UVTR head without denoising or IoU branch, 128 wide",
    "rays.far_radius": "rays/depth_aware_rgb_abl over depth_aware",
    "data.label_fraction": "experiment/paper_abl_detection_*: the official load_interval",
    # SpUNet-v1m1 (encoder=spunet_v1m1): its sizes over the LiDAR presets' VoxelNet sizes, its U-Net, Pointcept's wd
    **{f"encoder.{k}": "experiment/paper_*_spunet: SpUNet-v1m1's sizes over the LiDAR presets' VoxelNet sizes"
       for k in ("channels", "blocks_per_stage", "neck_scales", "out_channels", "in_channels", "input_stride")},
    "task.unet.": "experiment/*_spunet: the U-Net of encoder=spunet_v1m1",
    "task.optimizer.weight_decay": "experiment/paper_segmentation_lidar_spunet: Pointcept's 5e-3",
}


@functools.cache
def _load(path: str) -> dict:
    raw = OmegaConf.to_container(OmegaConf.load(CONF / f"{path}.yaml"))
    raw.pop("defaults", None)
    return raw


def _leaves(node, prefix: str):
    """Dotted keys a file sets ('???' declares a key the experiment sets; {} declares an empty node)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif node != "???":
        yield prefix


_REPO: list = []  # one Hydra config repository whose file cache the compositions of this module share


def composed_files(overrides: list[str]) -> list[tuple[str, str]]:
    """(config path, package) of every file the run composes, in merge order (Hydra's own files left out): Hydra's
    ``compute_defaults_list``, with one file cache for all calls (each call would re-read every YAML file)."""
    from hydra._internal.defaults_list import create_defaults_list
    from hydra.core.override_parser.overrides_parser import OverridesParser

    loader = GlobalHydra.instance().config_loader()
    if not _REPO:
        _REPO.append(loader._parse_overrides_and_create_caching_repo("train", [])[1])
    parsed = OverridesParser.create().parse_overrides(list(overrides))
    defaults = create_defaults_list(repo=_REPO[0], config_name="train", overrides_list=parsed, prepend_hydra=True,
                                    skip_missing=False).defaults
    return [(d.config_path, d.package or "") for d in defaults if not d.config_path.startswith("hydra/")]


def keys_set_twice(overrides: list[str]) -> dict[str, list[str]]:
    """{key: files} for every key more than one composed file sets (a file setting a whole node counts for the
    keys inside it that another file sets)."""
    setters: dict[str, list[str]] = {}
    for path, package in composed_files(overrides):
        for key in _leaves(_load(path), package):
            setters.setdefault(key, []).append(path)
    out = {k: v for k, v in setters.items() if len(v) > 1}
    for key, files in setters.items():  # an ancestor of `key` that another file sets whole
        parts = key.split(".")
        for n in range(1, len(parts)):
            outer = setters.get(".".join(parts[:n]))
            if outer and set(files) - set(outer):
                out[".".join(parts[:n])] = outer + [f for f in files if f not in outer]
    return out


def _allowed(key: str, files: list[str]) -> bool:
    later = files[1:]  # the files after the first (the declaring one) override it
    if all(f.startswith(ALLOWED_SIZES) for f in later) and not any(f.startswith("experiment/") for f in files):
        return True
    return any(key == k or (k.endswith((".", "_")) and key.startswith(k)) for k in ALLOWED)


@pytest.fixture(scope="module")
def hydra_conf():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        yield
    _REPO.clear()
    GlobalHydra.instance().clear()


def test_no_key_is_set_twice_outside_the_allow_list(hydra_conf):
    bad: dict[str, set[str]] = {}
    for overrides in RUNS:
        for preset in PRESETS:
            for key, files in keys_set_twice([*overrides, f"preset={preset}"]).items():
                if not _allowed(key, files):
                    bad.setdefault(key, set()).add(" > ".join(files))
    assert not bad, "keys set by more than one file (docs/configs.md): " + "; ".join(
        f"{k}: {min(v)}" for k, v in sorted(bad.items()))


def test_the_scan_finds_a_key_set_twice(hydra_conf):
    """The detector itself: the task's learning rate is declared '???' and set once; a command-line experiment over
    its base sets it twice (allowed), and the size files of a preset override the component."""
    once = keys_set_twice(["task=pretrain", "modality=lidar"])
    assert "task.optimizer.lr" not in once and once["encoder.channels"] == ["encoder/voxelnet", "preset/cpu/lidar"]
    paper = keys_set_twice(["experiment=paper_pretrain_lidar"])
    assert paper["task.optimizer.lr"] == ["experiment/pretrain_lidar", "experiment/paper_pretrain_lidar"]
    assert not _allowed("task.loss_weights.depth", ["task/pretrain", "experiment/pretrain_lidar"])
    assert not _allowed("mask.ratio", ["experiment/x", "preset/cpu/common"])  # a preset over a recipe: refused


def test_a_run_composes_components_one_preset_folder_and_one_experiment(hydra_conf):
    files = [p for p, _ in composed_files(["modality=camera", "preset=test"])]
    print("\n".join(files))
    assert files[0] == "train"
    extra = [f for f in files[1:] if f.split("/")[0] in ("preset", "experiment")]
    assert extra == ["preset/test/data_synthetic", "preset/test/common", "preset/test/camera",
                     "preset/test/head_center", "experiment/pretrain_camera"]
    groups = {f.split("/")[0] for f in files[1:]} - {"preset", "experiment"}
    assert groups == {"paths", "data", "encoder", "mask", "neck", "field", "renderer", "head", "rays", "task",
                      "scheduler", "trainer", "callbacks", "logger", "fpn", "view_transform", "modality", "pretext"}
    assert files.index("experiment/pretrain_camera") == len(files) - 1  # the recipe's values merge last
    # one preset folder, also where the experiment picks the preset (and the detection head's sizes)
    paper = [p for p, _ in composed_files(["experiment=paper_detection_lidar"])]
    assert [f for f in paper if f.startswith("preset/")] == ["preset/paper/data_synthetic", "preset/paper/common",
                                                               "preset/paper/lidar"]
    test = [p for p, _ in composed_files(["task=detection", "head=uvtr", "preset=test"])]
    assert "preset/test/head_uvtr" in test and not any(f.startswith(("recipe/", "preset_")) for f in test)
