"""Every option of every group composes; bad values fail at start naming the key."""
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf, open_dict

from tests.conftest import CONF, OFFICIAL_INIT, ROOT, compose_config, compose_with_init
from unipad.app.config_checks import check_config
from unipad.app.stages import finetune_overrides

GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir() and p.name != "hydra")
OPTIONS = [(g, f.stem) for g in GROUPS for f in sorted((CONF / g).glob("*.yaml"))]
# the preset folders' files (conf/preset/<size>/<file>.yaml), each composed by the choices that select it
OPTIONS += [("preset", f"{f.parent.name}/{f.stem}") for f in sorted((CONF / "preset").glob("*/*.yaml"))]
CAMERA_ONLY = {"fpn", "view_transform"}
FUSION_ONLY = {"fuser"}  # groups the camera/fusion modalities bring in


# the experiments chosen by the task and modality (`${task}_${modality}`): option "a_b" = those choices
PAIRED = {f"{t}_{m}" for t in ("pretrain", "detection", "segmentation") for m in ("lidar", "camera", "fusion")}
# groups a renderer pulls in below its own node: the override names the group at that package
NESTED = {"field": "field@renderer.field"}


def _modality_for(group: str, option: str) -> str:
    if group in FUSION_ONLY:
        return "fusion"
    if group in CAMERA_ONLY or option.startswith("convnext") or option == "image_patches":
        return "camera"
    return "lidar"


# the 2D stage's groups compose within its experiment (it picks data=image_pool and a pretext)
TWO_D = {("task", "pretrain2d"): ["experiment=pretrain2d_spark"],
         ("experiment", "pretrain2d_camera"): ["experiment=pretrain2d_spark"],
         ("data", "image_pool"): ["experiment=pretrain2d_spark"],
         ("pretext2d", "spark"): ["experiment=pretrain2d_spark"],
         ("pretext2d", "semantic"): ["experiment=pretrain2d_semantic"],
         ("pretext2d", "mono3d"): ["experiment=pretrain2d_mono3d"]}


def _overrides_for(group: str, option: str, tmp_path: Path) -> list[str]:
    if (group, option) in TWO_D:
        return TWO_D[group, option] + (["preset=test"] if group == "data" else [])
    if group == "preset":  # <size>/<file>: the size and the choice that selects the file
        size, name = option.split("/")
        if name == "data_image_pool":
            return ["experiment=pretrain2d_spark", f"preset={size}"]
        choice = {"common": [], "lidar": [], "camera": ["modality=camera"], "fusion": ["modality=fusion"]}.get(name)
        if choice is None:
            kind, value = name.split("_", 1)
            choice = [f"data={value}"] if kind == "data" else ["task=detection", f"head={value}"]
        out = [f"preset={size}", *choice]
    elif group == "experiment" and option in PAIRED:
        task, modality = option.split("_")
        out = [f"task={task}", f"modality={modality}"]  # which selects exactly this experiment file
    elif group in ("modality", "experiment"):  # an experiment sets its own task and modality
        out = [f"{group}={option}"]
    elif group in NESTED:
        out = [f"{NESTED[group]}={option}"]
    else:
        out = [f"{group}={option}", f"modality={_modality_for(group, option)}"]
    if "data=nuscenes" in out or (group == "data" and option == "nuscenes"):
        out.append(f"data.root={tmp_path}")  # the one mandatory key
    return [o for o in out if o]


@pytest.mark.parametrize("group,option", OPTIONS, ids=[f"{g}={o}" for g, o in OPTIONS])
def test_every_option_composes_and_resolves(group, option, tmp_path):
    cfg = compose_with_init(_overrides_for(group, option, tmp_path), tmp_path)
    OmegaConf.resolve(cfg)  # every interpolation resolves
    if (group, option) == ("trainer", "ddp") and not torch.cuda.is_available():  # DDP over GPUs, on a CPU machine
        with pytest.raises(ValueError, match=r"^trainer\.accelerator=gpu: torch sees no CUDA device"):
            check_config(cfg)
        return
    check_config(cfg)


@pytest.mark.parametrize("preset", ["test", "cpu", "paper"])
@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_every_modality_composes_with_every_preset(modality, preset, tmp_path):
    cfg = compose_with_init([f"modality={modality}", f"preset={preset}"], tmp_path)
    OmegaConf.resolve(cfg)
    check_config(cfg)
    assert set(cfg.branches) == {"lidar": {"lidar"}, "camera": {"camera"}, "fusion": {"lidar", "camera"}}[modality]


def test_swapping_renderer_changes_only_renderer(tmp_path):
    a = OmegaConf.to_container(compose_config([], run_dir=tmp_path), resolve=True)
    b = OmegaConf.to_container(compose_config(["renderer.field.sdf_layers=4"], run_dir=tmp_path), resolve=True)
    changed = {k for k in a if a[k] != b[k]}
    assert changed == {"renderer", "task"}  # the task holds the renderer by interpolation
    assert a["task"]["renderer"] == a["renderer"] and b["task"]["renderer"]["field"]["sdf_layers"] == 4


@pytest.mark.parametrize(
    "override,match",
    [
        ("mask.ratio=1.2", r"mask.ratio=1.2: expected a value in \(0, 1\)"),
        ("mask.ratio=0", r"mask.ratio=0"),
        ("modality=fusion lidar_mask.ratio=1.0", r"lidar_mask.ratio=1.0: expected a value in \(0, 1\)"),
        ("modality=camera mask.ratio=-0.1", r"mask.ratio=-0.1"),
        ("grid.voxel_size=[0.7,1.0,1.5]", r"grid.voxel_size.x=0.7 does not divide"),
        ("budget.rays_per_frame=0", r"budget.rays_per_frame=0"),
        ("encoder.input_stride=[3,4,4]", r"encoder.input_stride"),
        ("renderer.n_samples=0", r"renderer.n_samples=0"),
        ("renderer.field.sdf_layers=0", r"renderer.field.sdf_layers=0"),
        ("task.loss_weights.depth=-1", r"task.loss_weights.depth=-1"),
    ],
)
def test_bad_values_fail_naming_the_key(override, match, tmp_path):
    cfg = compose_config(override.split(), run_dir=tmp_path)
    with pytest.raises(ValueError, match=match):
        check_config(cfg)


SWEEPS = sorted((ROOT / "sweeps").glob("*.yaml"))


def compose_sweep(sweep: Path, overrides: list[str], run_dir: Path):
    """The sweep file composed with ``overrides``; Hydra must be initialised on ``sweep.parent`` (the caller's
    ``initialize_config_dir``: once per sweep, not per job, saves a third of each composition)."""
    from hydra import compose

    return compose(
        config_name=sweep.stem,
        overrides=[f"hydra.searchpath=[file://{CONF}]", f"paths.run_dir={run_dir}", *overrides],
        return_hydra_config=True,
    )


@pytest.mark.parametrize("sweep", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_every_sweep_composes_and_sweeps_existing_keys(sweep, tmp_path):
    """A renamed parameter must fail here: every swept key exists in the composed config."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(sweep.parent), version_base="1.3"):
        _check_sweep(sweep, tmp_path)


def _check_sweep(sweep: Path, tmp_path: Path) -> None:
    cfg = compose_sweep(sweep, [], tmp_path)
    # the ablation pipeline (experiment=paper_abl_*) freezes the ConvNeXt stem: its users give trained weights
    init = OFFICIAL_INIT if int((cfg.get("encoder") or {}).get("frozen_stages", -1)) >= 0 else []
    params = cfg.hydra.sweeper.params
    assert params, f"{sweep.name} sweeps nothing"
    for key, values in params.items():
        is_group = (CONF / key).is_dir() or (sweep.parent / key).is_dir()
        if not is_group:
            assert OmegaConf.select(cfg, key, default="__absent__") != "__absent__", (
                f"{sweep.name}: swept key {key} is not in the composed config"
            )
        for value in str(values).split(","):
            job = compose_sweep(sweep, [f"{key}={value}", *init], tmp_path)
            if is_group:
                assert job.hydra.runtime.choices[key] == value
            else:
                assert str(OmegaConf.select(job, key)) == value
            with open_dict(job):
                del job["hydra"]
            check_config(job)
            if job.get("finetune"):  # the fine-tune stage of this job composes and passes the checks too
                ft = compose_sweep(sweep, finetune_overrides([f"{key}={value}", *init], list(job.finetune), tmp_path,
                                                             tmp_path / "pretrained.pt"), tmp_path)
                assert ft.finetune is None and ft.pretrained in (str(tmp_path / "pretrained.pt"), None)
                with open_dict(ft):
                    del ft["hydra"]
                check_config(ft)


@pytest.mark.parametrize("modality", ["camera", "fusion"])
@pytest.mark.parametrize("rays", sorted(p.stem for p in (CONF / "rays").glob("*.yaml") if p.stem not in ("lidar_origin", "camera_or_lidar")))
def test_every_camera_ray_option_builds_under_camera_modalities(modality, rays, tmp_path):
    """A modality must not set keys that only one ray option takes (rays=random under modality=camera)."""
    from hydra.utils import instantiate

    cfg = compose_config([f"modality={modality}", f"rays={rays}", "preset=test"], run_dir=tmp_path)
    assert type(instantiate(cfg.rays)).__name__.endswith("Rays")


def test_model_config_diff_names_model_keys_and_ignores_training_ones(tmp_path):
    """A resume may change schedules, budgets, data and loss weights, not the model."""
    from omegaconf import OmegaConf

    from unipad.app.config_checks import model_config_diff

    def resolved(*overrides):
        return OmegaConf.to_container(compose_config(["preset=test", *overrides], run_dir=tmp_path), resolve=True)

    base = resolved()
    assert model_config_diff(base, resolved("trainer.max_steps=50", "trainer.max_epochs=9", "budget.rays_per_frame=64",
                                            "task.loss_weights.depth=3", "data.batch_size=1", "seed=4")) == []
    assert model_config_diff(base, resolved("encoder.channels=[16,32]")) == ["encoder.channels: [8, 16] -> [16, 32]"]
    diffs = model_config_diff(base, resolved("renderer=gaussian"), limit=2)
    assert diffs[0].startswith("renderer._target_: unipad.renderers.neus.NeuSRenderer -> ") and diffs[-1].startswith(
        "... ")


def test_render_memory_estimate_and_budget(tmp_path):
    """rays x samples x bytes per sample; refused above budget.max_memory_gb with the estimate in the line."""
    from unipad.app.config_checks import BYTES_PER_SAMPLE, check_memory_budget, render_memory_estimate

    cfg = compose_config(["preset=test", "budget.rays_per_frame=1000", "data.batch_size=2"], run_dir=tmp_path)
    est, how = render_memory_estimate(cfg)
    rays = max(1000, cfg.budget.rays_per_view * len(cfg.data.get("cameras") or [None] * 6))
    samples = cfg.renderer.n_samples + cfg.renderer.n_importance + 1
    assert est == 2 * rays * samples * BYTES_PER_SAMPLE[False] and how.startswith("2 frames x 1000 rays")
    rgb, _ = render_memory_estimate(compose_config(["preset=test", "modality=camera"], run_dir=tmp_path))
    assert rgb > 0
    check_memory_budget(compose_config(["preset=test", "budget.max_memory_gb=1"], run_dir=tmp_path))
    with pytest.raises(ValueError, match=r"^budget\.rays_per_frame=.*more than budget\.max_memory_gb=0\.001"):
        check_memory_budget(compose_config(["preset=test", "budget.max_memory_gb=0.001"], run_dir=tmp_path))
    seg = compose_config(["preset=test", "task=segmentation", "budget.max_memory_gb=1e-9"], run_dir=tmp_path)
    assert render_memory_estimate(seg) == (0.0, "")  # no render head: nothing to bound
    check_memory_budget(seg)


def test_more_cpu_ranks_than_cores_is_said(tmp_path, caplog, monkeypatch):
    import os

    cfg = compose_with_init(["trainer=ddp_cpu", "trainer.devices=4", "threads=1"], tmp_path)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    with caplog.at_level("WARNING", logger="unipad"):
        check_config(cfg)
    assert "trainer.devices=4: 4 DDP ranks as CPU processes on a machine with 2 cores share them" in caplog.text
    caplog.clear()
    cfg.trainer.devices = 2
    with caplog.at_level("WARNING", logger="unipad"):
        check_config(cfg)
    assert "DDP ranks" not in caplog.text
