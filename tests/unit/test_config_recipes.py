"""Recipes (conf/experiment/<task>_<modality>.yaml, chosen by task x modality) and the named experiments
(conf/experiment/): every one composes, a recipe is its task/modality pair, presets hold no learning rates, and the
wrong combinations answer with one line."""
from __future__ import annotations

import subprocess
import sys

import pytest
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from tests.conftest import CONF, OFFICIAL_INIT, ROOT, compose_with_init
from unipad.app.config_checks import check_config, check_recipe, check_recipe_overrides
from unipad.app.stages import finetune_overrides

TASKS = sorted(p.stem for p in (CONF / "task").glob("*.yaml"))
MODALITIES = sorted(p.stem for p in (CONF / "modality").glob("*.yaml"))
RECIPES = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")
                 if p.stem.count("_") == 1 and p.stem.split("_")[0] in TASKS and p.stem.split("_")[1] in MODALITIES)
EXPERIMENTS = sorted(str(p.relative_to(CONF / "experiment").with_suffix(""))
                     for p in (CONF / "experiment").rglob("*.yaml"))  # gain/quick/seg ...
# the benchmark's experiments (gain/<preset>/<kind>) are composed by tests/unit/benchmarks/test_pretrain_gain_plan.py
RUN_EXPERIMENTS = [e for e in EXPERIMENTS if not e.startswith("gain/")]


# the 2D stage's recipe is run through one experiment per pretext (they pick data=image_pool and the pretext)
TWO_D = {"pretrain2d_spark": "spark", "pretrain2d_semantic": "semantic"}
RUN_RECIPES = [r for r in RECIPES if r != "pretrain2d_camera"]


def _compose(overrides: list[str], tmp_path):
    """(config without the hydra node, Hydra's group choices); a frozen ConvNeXt stem gets a named weights file."""
    return compose_with_init(overrides, run_dir=tmp_path, with_choices=True)


def test_the_eight_recipes_exist():
    assert RECIPES == ["detection_camera", "detection_fusion", "detection_lidar", "pretrain2d_camera",
                       "pretrain_camera", "pretrain_fusion", "pretrain_lidar", "segmentation_lidar"]
    assert {f"paper_{r}" for r in RUN_RECIPES} | set(RUN_RECIPES) | set(TWO_D) <= set(EXPERIMENTS)


@pytest.mark.parametrize("name,pretext", sorted(TWO_D.items()))
def test_2d_stage_experiments_equal_their_groups(name, pretext, tmp_path):
    named, _ = _compose([f"experiment={name}"], tmp_path)
    pair, _ = _compose(["task=pretrain2d", "modality=camera", "data=image_pool", f"pretext2d={pretext}",
                         "trainer.max_epochs=6"], tmp_path)
    assert OmegaConf.to_container(named) == OmegaConf.to_container(pair)
    assert named.recipe.name == "pretrain2d_camera" and named.data.seed == 1000  # the pool's own world seed
    assert list(named.encoder.out_indices) == [0, 1, 2, 3] and named.callbacks.render_maps is None


def _selecting(name: str) -> list[str]:
    """The overrides that select an experiment: a task and modality's own recipe is chosen by them."""
    if name in RECIPES:
        task, modality = name.split("_")
        return [f"task={task}", f"modality={modality}"] + (["experiment=pretrain2d_spark"] * (task == "pretrain2d"))
    return [f"experiment={name}"]


@pytest.mark.parametrize("name", RUN_EXPERIMENTS)
def test_every_experiment_composes_and_passes_the_checks(name, tmp_path):
    cfg, choices = _compose(_selecting(name), tmp_path)
    OmegaConf.resolve(cfg)
    check_config(cfg)
    check_recipe(cfg, choices)
    assert cfg.recipe.name == f"{choices['task']}_{choices['modality']}"
    if not name.endswith("/common"):  # common.yaml: what a benchmark preset's job kinds share
        assert (cfg.recipe.schedule == "official") == (choices["preset"] == "paper"), name


@pytest.mark.parametrize("preset", ["cpu"])  # presets set sizes only (test_presets_set_sizes_only): one suffices
@pytest.mark.parametrize("recipe", RUN_RECIPES)
def test_experiment_equals_its_task_modality_pair(recipe, preset, tmp_path):
    task, modality = recipe.split("_")
    named, named_choices = _compose([f"task={task}", f"modality={modality}", f"experiment={recipe}",
                                     f"preset={preset}"], tmp_path)
    pair, pair_choices = _compose([f"task={task}", f"modality={modality}", f"preset={preset}"], tmp_path)
    assert OmegaConf.to_container(named) == OmegaConf.to_container(pair)
    assert named.recipe.name == pair.recipe.name == recipe
    assert named_choices["experiment"] == pair_choices["experiment"] == recipe  # chosen by the task and modality
    with pytest.raises(ValueError, match=rf"^experiment={recipe} is the recipe that task={task} modality={modality} "
                                         rf"choose: give task={task} modality={modality} instead$"):
        check_recipe_overrides([f"experiment={recipe}"] + ["task=segmentation"] * (task != "segmentation"), CONF)


def _lr_keys(node, path=""):
    """Dotted keys of a YAML tree that set a learning rate (lr, max_lr, ..., the optimizer, lr multipliers)."""
    if isinstance(node, dict):
        for k, v in node.items():
            key = f"{path}.{k}" if path else str(k)
            if k == "lr" or str(k).endswith("_lr") or k in ("optimizer", "lr_mult"):
                yield key
            else:
                yield from _lr_keys(v, key)


def test_presets_set_sizes_only():
    files = sorted((CONF / "preset").glob("*/*.yaml"))
    assert len(files) >= 21  # per size: common, a file per modality, per data source, per head
    bad = {str(f.relative_to(CONF)): keys for f in files
           if (keys := list(_lr_keys(OmegaConf.to_container(OmegaConf.load(f)))))}
    assert not bad, f"learning rates belong to the recipes (conf/experiment/), not to presets: {bad}"
    # what the scan finds (the old cpu_lidar.yaml set both)
    found = _lr_keys({"task": {"optimizer": {"lr": 1.0}}, "scheduler": {"max_lr": 1.0, "warmup_steps": 16}})
    assert list(found) == ["task.optimizer", "scheduler.max_lr"]


# (recipe, task.optimizer.lr, scheduler.max_lr or None): the short schedule of the plain recipe (preset=cpu, the
# default), the official one of experiment=paper_<recipe> (preset=paper)
SHORT = [("pretrain_lidar", 2e-4, 4e-3), ("pretrain_camera", 1e-3, None), ("pretrain_fusion", 1e-3, None),
         ("detection_lidar", 2e-4, 4e-3), ("detection_camera", 1e-3, None), ("detection_fusion", 1e-3, None),
         ("segmentation_lidar", 2e-4, 4e-3)]
OFFICIAL = [("pretrain_lidar", 2e-5, 2e-4), ("pretrain_camera", 2e-4, None), ("pretrain_fusion", 2e-4, None),
            ("detection_lidar", 1e-4, 1e-3), ("detection_camera", 2e-4, None), ("detection_fusion", 4e-5, 4e-4),
            ("segmentation_lidar", 2e-3, 2e-3)]


@pytest.mark.parametrize("schedule", ["short", "official"])
def test_learning_rates_of_each_schedule(schedule, tmp_path):
    for recipe, lr, max_lr in SHORT if schedule == "short" else OFFICIAL:
        task, modality = recipe.split("_")
        overrides = [f"task={task}", f"modality={modality}"] if schedule == "short" else [f"experiment=paper_{recipe}"]
        cfg, choices = _compose(overrides, tmp_path)
        assert choices["preset"] == ("cpu" if schedule == "short" else "paper")
        assert cfg.task.optimizer.lr == pytest.approx(lr), recipe
        assert cfg.scheduler.get("max_lr") == (None if max_lr is None else pytest.approx(max_lr)), recipe
        if "camera" in recipe or "fusion" in recipe:
            # 0.1 x on trained weights only: the paper experiments name an ImageNet-style file, the CPU recipes
            # start from random weights unless told (encoder.init=file|stage or a pretrained= hand-off)
            # (the paper fusion fine-tune also lowers its other pre-trained parts: test_paper_preset.py)
            assert cfg.task.lr_mult["branches.camera.backbone"] == (1.0 if schedule == "short" else 0.1), recipe
            init, _ = _compose([*overrides, *OFFICIAL_INIT], tmp_path)
            assert init.task.lr_mult["branches.camera.backbone"] == 0.1, recipe
            assert set(init.task.lr_mult) == {"branches.camera.backbone"} or recipe == "detection_fusion", recipe
            if task == "detection":
                tuned, _ = _compose([*overrides, "pretrained=RUN/pretrained.pt"], tmp_path)
                assert set(tuned.task.lr_mult.values()) == {0.1}, recipe  # every listed part is trained
            if max_lr is None:  # warm-up + cosine (the paper fusion fine-tune is one-cycle, as the official cyclic)
                assert cfg.scheduler.warmup_steps == (16 if schedule == "short" else 500)  # the preset's warm-up


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_paper_detection_uses_the_uvtr_head_and_the_cpu_default_the_center_head(modality, tmp_path):
    cfg, choices = _compose([f"experiment=paper_detection_{modality}"], tmp_path)
    assert choices["head"] == "uvtr" and choices["preset@head"] == "paper/head_uvtr"
    assert cfg.head._target_ == "unipad.heads.uvtr_head.UVTRHead"
    assert (cfg.head.num_queries, cfg.head.num_layers, cfg.head.embed_dims, cfg.head.max_boxes) == (900, 6, 256, 300)
    assert list(cfg.head.code_weights) == [2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2]
    assert cfg.neck.out_channels == 256 and cfg.head.attn_dropout is None  # the official widths, dropout 0.1
    cpu, cpu_choices = _compose(["task=detection", f"modality={modality}"], tmp_path)
    assert cpu_choices["head"] == "center" and cpu.head._target_ == "unipad.heads.center_head.CenterHead"
    if modality == "lidar":  # the official UVTR-L fine-tune: clip 10, 20 epochs; 3 Conv3d before the head
        assert cfg.trainer.gradient_clip_val == 10.0 and cfg.trainer.max_epochs == 20
        assert cfg.neck.num_layers == 3 and cpu.neck.num_layers == 3


def test_paper_experiment_is_the_official_lidar_schedule(tmp_path):
    cfg, choices = _compose(["experiment=paper_pretrain_lidar"], tmp_path)
    assert choices["preset"] == "paper" and choices["preset@_global_"] == "paper/lidar"
    assert cfg.task.optimizer.lr == pytest.approx(2e-5) and cfg.scheduler.max_lr == pytest.approx(2e-4)
    assert list(cfg.grid.voxel_size) == [0.6, 0.6, 1.6] and cfg.encoder.out_channels == 256
    check_recipe(cfg, choices)
    # a command-line group override wins over the experiment's: official rates at CPU sizes, on purpose
    cpu, cpu_choices = _compose(["experiment=paper_pretrain_lidar", "preset=cpu"], tmp_path)
    assert cpu_choices["preset"] == "cpu" and cpu.scheduler.max_lr == pytest.approx(2e-4)


@pytest.mark.parametrize("overrides", [["preset=paper"], ["preset=paper", "task=segmentation"],
                                       ["preset=paper", "modality=camera", "task=detection"]])
def test_paper_preset_with_the_implicit_recipe_is_refused(overrides, tmp_path):
    cfg, choices = _compose(overrides, tmp_path)
    pair = f"{choices['task']}_{choices['modality']}"
    with pytest.raises(ValueError, match=rf"^preset=paper runs the official schedule: use experiment=paper_{pair} "):
        check_recipe(cfg, choices)
    explicit, explicit_choices = _compose([*overrides, f"experiment={pair}"], tmp_path)  # chosen on purpose
    check_recipe(explicit, explicit_choices, [*overrides, f"experiment={pair}"])


def test_an_experiment_with_another_task_is_refused(tmp_path):
    cfg, choices = _compose(["experiment=paper_pretrain_lidar", "task=segmentation"], tmp_path)
    assert choices["experiment"] == "paper_pretrain_lidar" and cfg.scheduler.max_lr == pytest.approx(2e-4)  # the trap
    refused = (r"^experiment=paper_pretrain_lidar is the official-schedule recipe of pretrain_lidar, not of "
               r"task=segmentation modality=lidar: use experiment=paper_segmentation_lidar$")
    with pytest.raises(ValueError, match=refused):
        check_recipe(cfg, choices)
    # the task and modality choose their own recipe: the pair's
    cfg, choices = _compose(["task=segmentation"], tmp_path)
    check_recipe(cfg, choices)
    assert cfg.recipe.name == "segmentation_lidar"
    # a plain recipe named for another pair: one line naming the spelling that selects it
    cfg, choices = _compose(["experiment=pretrain_lidar", "task=segmentation"], tmp_path)
    with pytest.raises(ValueError, match=r"^experiment=pretrain_lidar is the short-schedule recipe of pretrain_lidar, "
                                         r"not of task=segmentation modality=lidar: use task=segmentation modality=lidar"):
        check_recipe(cfg, choices)


def test_finetune_stage_of_a_paper_experiment_is_checked(tmp_path):
    """train.py composes a later stage with its recipe check: the pre-training experiment's official rates
    must not reach the fine-tune silently."""
    sys.path.insert(0, str(ROOT))
    import train

    overrides = finetune_overrides(["experiment=paper_pretrain_lidar"], ["task=segmentation"], tmp_path,
                                   tmp_path / "pretrained.pt")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        with pytest.raises(ValueError, match="use experiment=paper_segmentation_lidar"):
            train._compose_stage("train", overrides)
        ok = train._compose_stage("train", ["experiment=paper_segmentation_lidar", f"paths.run_dir={tmp_path}"])
    assert "hydra" not in ok and ok.scheduler.max_lr == pytest.approx(2e-3)


@pytest.mark.parametrize(
    "args,match",
    [
        (["task=segmentation", "modality=camera"], "task=segmentation modality=camera: no recipe"),
        (["task=pretrain2d", "modality=lidar"], "task=pretrain2d modality=lidar: no recipe"),
        (["-m", "task=pretrain,segmentation", "modality=camera"], "task=segmentation modality=camera"),
        (["experiment=nope"], "experiment=nope: no conf/experiment/nope.yaml"),
    ],
)
def test_unsupported_choices_fail_before_hydra(args, match):
    with pytest.raises(ValueError, match=match) as e:
        check_recipe_overrides(args, CONF)
    assert "segmentation_lidar" in str(e.value)


@pytest.mark.parametrize("args,match", [
    (["modality=lidr"], r"^unknown modality 'lidr'; did you mean lidar\? \(camera, fusion, lidar\)$"),
    (["task=detecton", "modality=camera"], r"^unknown task 'detecton'; did you mean detection\? "),
    (["-m", "modality=lidar,foo"], r"^unknown modality 'foo'; \(camera, fusion, lidar\)$"),
    (["recipe=pretrain_lidar"], (r"^recipe=pretrain_lidar: no config group recipe any more; the recipe is the "
                                 r"experiment: experiment=NAME \(conf/experiment/NAME.yaml\)$")),
    (["preset=tst"], r"^unknown preset 'tst'; did you mean test\? \(cpu, paper, test\)$"),
    (["preset_modality=cpu_lidar"], (r"^preset_modality=cpu_lidar: no config group preset_modality any more; the "
                                     r"sizes are the files of conf/preset/<preset>/: preset=test\|cpu\|paper$")),
])
def test_a_typo_in_a_group_value_is_named_before_the_recipe(args, match):
    with pytest.raises(ValueError, match=match):
        check_recipe_overrides(args, CONF)


@pytest.mark.parametrize("args", [[], ["task=segmentation"], ["modality=camera", "task=detection"],
                                  ["experiment=gain/quick/seg"], ["experiment=null", "task=segmentation"],
                                  ["--config-dir", "sweeps", "--config-name", "mask_ratio", "modality=foo"],
                                  ["modality=glob(*)"], ["--cfg", "job", "-p", "task", "task=detection"]])
def test_supported_choices_pass_before_hydra(args):
    check_recipe_overrides(args, CONF)


@pytest.mark.parametrize("args", [["task=segmentation", "modality=camera"], ["experiment=nope"]])
def test_unsupported_pair_is_one_line_from_train_py(args, tmp_path):
    out = subprocess.run([sys.executable, "train.py", *args, f"hydra.run.dir={tmp_path}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "segmentation_lidar" in lines[0], out.stderr


def test_paper_preset_is_refused_by_train_py(tmp_path):
    out = subprocess.run([sys.executable, "train.py", "preset=paper", "task=segmentation", f"hydra.run.dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        ("error: preset=paper runs the official schedule: use experiment=paper_segmentation_lidar "
         "(or give experiment=... explicitly)")]


def test_a_pretext_outside_pretraining_is_one_line(tmp_path):
    cfg, choices = _compose(["task=detection", "pretext=occupancy"], tmp_path)
    with pytest.raises(ValueError, match=r"^pretext=occupancy is a pre-training objective: expected task=pretrain, "
                                         r"got task=detection$"):
        check_recipe(cfg, choices)
