"""benchmarks/pretrain_gain.py: its presets are experiment files, every pre-trained arm waits for its own seed's
pre-training."""
import sys
import threading
import time

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from tests.conftest import CONF, ROOT
from unipad.config_checks import check_recipe

sys.path.insert(0, str(ROOT / "benchmarks"))
import pretrain_gain  # noqa: E402


def test_plan_lists_every_arm_and_its_dependency(tmp_path):
    jobs = pretrain_gain.plan("default", [0, 1], list(pretrain_gain.STUDIES), tmp_path, ["threads=1"],
                              {"seg": ["trainer.max_epochs=3"]})
    names = [j.name for j in jobs]
    assert len(names) == len(set(names)) == 2 * (2 + 3 * 2)
    by_name = {j.name: j for j in jobs}
    for j in jobs:
        assert "threads=1" in j.overrides and f"seed={j.name[-1]}" in j.overrides
        kind = j.name.rsplit("_s", 1)[0].removesuffix("_scratch").removesuffix("_pretrained")
        assert j.overrides[0] == f"experiment=gain/default/{kind}"  # the job kind's experiment file, then the rest
        assert ("trainer.max_epochs=3" in j.overrides) == (kind == "seg")
        if "_pretrained_" in j.name:
            pre = "pretrain_camera" if j.name.startswith("cam_det") else "pretrain_lidar"
            assert j.after == f"{pre}_s{j.name[-1]}"
            assert f"pretrained={tmp_path / j.after / 'pretrained.pt'}" in j.overrides
        else:
            assert j.after is None
        assert j.name in by_name and j.run_dir == tmp_path / j.name


def test_run_all_respects_dependencies_and_parallelism(tmp_path, monkeypatch):
    jobs = pretrain_gain.plan("quick", [0, 1], ["seg", "cam_det"], tmp_path, [])
    lock, running, peak, finished, started = threading.Lock(), [0], [0], set(), {}

    def fake_run_job(name, overrides, run_dir, log):
        with lock:
            started[name] = set(finished)
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.02)
        with lock:
            running[0] -= 1
            finished.add(run_dir.name)
        return {"val/x": 1.0}, 0.02

    monkeypatch.setattr(pretrain_gain, "run_job", fake_run_job)
    done = pretrain_gain.run_all(jobs, 2, lambda msg: None)
    assert set(done) == {j.name for j in jobs}
    assert peak[0] == 2
    for j in jobs:
        if j.after is not None:
            assert j.after in started[j.name], f"{j.name} started before {j.after} finished"


def test_presets_are_the_experiment_folders():
    assert pretrain_gain.presets() == ["default", "gpu", "quick"]
    assert set(pretrain_gain.KINDS) == {"pretrain_lidar", "pretrain_camera", "seg", "lidar_det", "cam_det"}


def test_bad_preset_or_kind_is_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        pretrain_gain.main(["--preset", "nope"])
    msg = str(e.value)
    assert msg.startswith("error: --preset 'nope': expected one of default, gpu, quick") and "\n" not in msg
    with pytest.raises(SystemExit, match=r"^error: --set 'bad:x=1': expected KIND:KEY=VALUE"):
        pretrain_gain.main(["--preset", "quick", "--set", "bad:x=1"])


# kind -> (task, modality) of its recipe
RECIPE = {"pretrain_lidar": ("pretrain", "lidar"), "pretrain_camera": ("pretrain", "camera"),
          "seg": ("segmentation", "lidar"), "lidar_det": ("detection", "lidar"), "cam_det": ("detection", "camera")}
PRESET = {"quick": "test", "default": "cpu", "gpu": "paper"}  # the train.py preset of each benchmark preset


@pytest.mark.parametrize("preset", sorted(PRESET))
def test_every_job_kind_composes_with_its_recipe_and_the_shared_data(preset, tmp_path):
    """The protocol: one data set per preset (every arm and kind the same scenes), each kind its recipe; at the gpu
    preset the official schedules; fine-tunes validate at their last epoch (the only score reported)."""
    data = {}
    for kind in pretrain_gain.KINDS:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose("train", overrides=[pretrain_gain.experiment(preset, kind), f"paths.run_dir={tmp_path}"],
                          return_hydra_config=True)
        choices = cfg.hydra.runtime.choices
        assert (choices.task, choices.modality) == RECIPE[kind] and choices.preset == PRESET[preset], kind
        assert choices.data == "synthetic_nuscenes" and choices.logger == "none" and not cfg.validate_before_fit
        check_recipe(cfg, choices)
        assert cfg.recipe.schedule == ("official" if preset == "gpu" else "short")
        if not kind.startswith("pretrain"):
            assert cfg.trainer.max_epochs % cfg.trainer.check_val_every_n_epoch == 0, kind
        data[kind] = {k: cfg.data[k] for k in ("train_scenes", "val_scenes", "frames_per_scene", "seed")}
    assert len({str(d) for d in data.values()}) == 1, data
