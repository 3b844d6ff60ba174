"""benchmarks/pretrain_gain.py: its presets are experiment files, every pre-trained arm waits for its own seed's
pre-training."""
import json
import subprocess
import sys
import threading
import time

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from tests.conftest import CONF, ROOT
from unipad.app.config_checks import check_recipe

sys.path.insert(0, str(ROOT / "benchmarks"))
import pretrain_gain  # noqa: E402


def test_plan_lists_every_arm_and_its_dependency(tmp_path):
    jobs = pretrain_gain.plan("default", [0, 1], ["seg", "lidar_det", "cam_det"], tmp_path, ["threads=1"],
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
    assert set(pretrain_gain.KINDS) == {"pretrain_lidar", "pretrain_camera", "pretrain_fusion", "seg", "lidar_det",
                                        "cam_det", "fusion_det"}
    assert set(pretrain_gain.PROTOCOLS) == {"default", "gpu", "quick"}


def test_bad_preset_or_kind_is_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        pretrain_gain.main(["--preset", "nope"])
    msg = str(e.value)
    assert msg.startswith("error: --preset 'nope': expected one of default, gpu, quick") and "\n" not in msg
    with pytest.raises(SystemExit, match=r"^error: --set 'bad:x=1': expected KIND:KEY=VALUE"):
        pretrain_gain.main(["--preset", "quick", "--set", "bad:x=1"])


# kind -> (task, modality) of its recipe
RECIPE = {"pretrain_lidar": ("pretrain", "lidar"), "pretrain_camera": ("pretrain", "camera"),
          "pretrain_fusion": ("pretrain", "fusion"), "seg": ("segmentation", "lidar"),
          "lidar_det": ("detection", "lidar"), "cam_det": ("detection", "camera"), "fusion_det": ("detection", "fusion")}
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
        if cfg.trainer.check_val_every_n_epoch is None:  # a step budget: one validation, at the last step
            assert cfg.trainer.max_epochs == -1 and cfg.trainer.val_check_interval == cfg.trainer.max_steps > 0, kind
        else:
            assert cfg.trainer.max_epochs % cfg.trainer.check_val_every_n_epoch == 0, kind
        assert cfg.data.version == "v1.0-trainval" and cfg.data.seed == 0  # one world, scored by its custom splits
        data[kind] = {k: cfg.data[k] for k in ("train_scenes", "val_scenes", "frames_per_scene", "seed")}
    assert len({str(d) for d in data.values()}) == 1, data


def test_plan_with_label_fractions_pairs_arms_per_fraction(tmp_path):
    jobs = pretrain_gain.plan("default", [3], ["seg"], tmp_path, [], fractions=[0.05, 0.1, 1.0])
    names = [j.name for j in jobs]
    assert names == ["pretrain_lidar_s3",
                     "seg_scratch_f5_s3", "seg_pretrained_f5_s3", "seg_scratch_f10_s3", "seg_pretrained_f10_s3",
                     "seg_scratch_f100_s3", "seg_pretrained_f100_s3"]
    by_name = {j.name: j for j in jobs}
    for tag, frac in (("f5", "0.05"), ("f10", "0.1"), ("f100", "1")):
        for arm in ("scratch", "pretrained"):
            assert f"data.label_fraction={frac}" in by_name[f"seg_{arm}_{tag}_s3"].overrides
        assert by_name[f"seg_pretrained_{tag}_s3"].after == "pretrain_lidar_s3"  # one pre-training serves all
    assert pretrain_gain.fraction_tag(None) == "" and pretrain_gain.fraction_tag(0.025) == "_f2p5"


def test_paired_statistics_known_answer():
    # differences 0.1, 0.2, 0.3: mean 0.2, sample std 0.1, t = 0.2 / (0.1 / sqrt 3) = 3.4641
    r = pretrain_gain.paired([0.5, 0.4, 0.3], [0.6, 0.6, 0.6], higher=True)
    assert r["diff_mean"] == pytest.approx(0.2) and r["diff_std"] == pytest.approx(0.1)
    assert r["t"] == pytest.approx(0.2 / (0.1 / 3 ** 0.5)) and r["pretrained_better_seeds"] == 3
    low = pretrain_gain.paired([2.0, 2.0], [1.0, 2.5], higher=False)  # a loss: lower is better
    assert low["pretrained_better_seeds"] == 1 and low["diff_mean"] == pytest.approx(-0.25)
    one = pretrain_gain.paired([0.1], [0.2], higher=True)
    assert one["t"] != one["t"] and one["diff_std"] == 0.0  # nan: no spread from one seed


def test_label_efficiency_plot_is_written(tmp_path):
    rows = [{"study": "seg", "label": "LiDAR segmentation", "metric": "val/miou_devkit", "fraction": f,
             "scratch_mean": 0.1 + f / 2, "scratch_std": 0.01, "pretrained_mean": 0.15 + f / 3, "pretrained_std": 0.02}
            for f in (0.05, 0.1, 0.2, 1.0)]
    pretrain_gain.plot_label_efficiency(rows, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 1000


def test_one_shared_pre_training_serves_every_seed(tmp_path):
    jobs = pretrain_gain.plan("default", [0, 1, 2], ["seg", "lidar_det"], tmp_path, [], pretrain_seeds=[0])
    pre = [j for j in jobs if j.name.startswith("pretrain")]
    assert [j.name for j in pre] == ["pretrain_lidar_s0"] and "seed=0" in pre[0].overrides
    for j in jobs:
        if "_pretrained_" in j.name:
            assert j.after == "pretrain_lidar_s0" and f"seed={j.name[-1]}" in j.overrides  # the fine-tune's own seed
    cycled = pretrain_gain.plan("default", [0, 1, 2], ["seg"], tmp_path, [], pretrain_seeds=[5, 6])
    assert {j.name: j.after for j in cycled if "_pretrained_" in j.name} == {
        "seg_pretrained_s0": "pretrain_lidar_s5", "seg_pretrained_s1": "pretrain_lidar_s6",
        "seg_pretrained_s2": "pretrain_lidar_s5"}


def test_vary_runs_one_pre_training_and_arm_per_value_and_one_scratch_arm(tmp_path):
    variants = pretrain_gain.parse_vary("pretrain_lidar:mask.ratio=0.3,0.9")
    assert [v.tag for v in variants] == ["_ratio0p3", "_ratio0p9"]
    jobs = pretrain_gain.plan("default", [0, 1], ["seg", "cam_det"], tmp_path, [], fractions=[0.1],
                              pretrain_seeds=[0], variants=variants)
    by_name = {j.name: j for j in jobs}
    assert len(by_name) == len(jobs)
    assert by_name["pretrain_lidar_ratio0p3_s0"].overrides[-1] == "mask.ratio=0.3"
    assert "pretrain_camera_s0" in by_name  # the camera study's pre-training is not varied
    assert not any("ratio" in n for n in by_name if n.startswith(("pretrain_camera", "cam_det")))
    for seed in (0, 1):
        assert f"seg_scratch_f10_s{seed}" in by_name and by_name[f"seg_scratch_f10_s{seed}"].after is None
        for tag in ("_ratio0p3", "_ratio0p9"):
            assert by_name[f"seg_pretrained{tag}_f10_s{seed}"].after == f"pretrain_lidar{tag}_s0"
    # every fine-tune once: 2 seeds x (seg: 1 scratch + 2 variants, cam_det: 1 + 1)
    assert sum(not n.startswith("pretrain") for n in by_name) == 2 * (3 + 2)
    done = {j.name: ({"val/miou_devkit": 0.5 if "scratch" in j.name else 0.6, "val/loss": 1.0, "val/NDS": 0.1,
                      "val/mAP": 0.0}, 1.0) for j in jobs}
    rows = pretrain_gain.collate(done, ["seg", "cam_det"], [0, 1], [0.1], variants)
    assert [(r["study"], r["variant"]) for r in rows if r["metric"] in ("val/miou_devkit", "val/NDS")] == [
        ("seg", "mask.ratio=0.3"), ("seg", "mask.ratio=0.9"), ("cam_det", None)]
    text = pretrain_gain.table(rows, 2)
    assert "| pre-training |" in text and "| LiDAR segmentation | 10 % | mask.ratio=0.3 |" in text
    assert "| camera detection | 10 % | preset's |" in text


def test_vary_value_preset_is_the_plain_protocol_and_kinds_vary_together(tmp_path):
    """``preset`` names the preset's own setting: its jobs are the plain protocol's (reused when finished)."""
    variants = [v for item in ("pretrain_lidar:renderer=preset,gaussian", "pretrain_camera:renderer=preset,gaussian")
                for v in pretrain_gain.parse_vary(item)]
    assert [(v.kind, v.override, v.tag) for v in variants] == [
        ("pretrain_lidar", "", ""), ("pretrain_lidar", "renderer=gaussian", "_renderergaussian"),
        ("pretrain_camera", "", ""), ("pretrain_camera", "renderer=gaussian", "_renderergaussian")]
    jobs = pretrain_gain.plan("default", [0], ["seg", "cam_det"], tmp_path, [], fractions=[0.05], pretrain_seeds=[0],
                              variants=variants)
    plain = pretrain_gain.plan("default", [0], ["seg", "cam_det"], tmp_path, [], fractions=[0.05], pretrain_seeds=[0])
    by_name = {j.name: j for j in jobs}
    for j in plain:  # every plain job is in the varied plan, unchanged
        assert by_name[j.name].overrides == j.overrides
    assert by_name["pretrain_camera_renderergaussian_s0"].overrides[-1] == "renderer=gaussian"
    assert by_name["cam_det_pretrained_renderergaussian_f5_s0"].after == "pretrain_camera_renderergaussian_s0"
    assert len(jobs) == len(plain) + 4  # 2 pre-trainings + 2 pre-trained arms
    # the varied pre-training against the preset's own: paired over seeds, scratch not involved
    def miou(name):  # gaussian arm 0.05 above the preset's on every seed
        return (0.35 if "renderergaussian" in name else 0.3 if "pretrained" in name else 0.1) + 0.01 * int(name[-1])

    done = {j.name: ({"val/miou_devkit": miou(j.name), "val/loss": 1.0}, 1.0)
            for j in pretrain_gain.plan("default", [0, 1], ["seg"], tmp_path, [], fractions=[0.05],
                                        pretrain_seeds=[0], variants=variants[:2])}
    rows = pretrain_gain.collate(done, ["seg"], [0, 1], [0.05], variants[:2])
    vs = pretrain_gain.versus_preset(rows)
    scores = [r for r in vs if r["metric"] == "val/miou_devkit"]
    assert len(scores) == 1 and scores[0]["variant"] == "renderer=gaussian"
    assert scores[0]["diff_mean"] == pytest.approx(0.05) and scores[0]["pretrained_better_seeds"] == 2
    assert "| LiDAR segmentation | 5 % | renderer=gaussian | mIoU" in pretrain_gain.versus_table(vs, 2)


@pytest.mark.parametrize("bad", ["seg:mask.ratio=0.3", "pretrain_lidar:mask.ratio=", "pretrain_lidar:=0.3",
                                 "pretrain_lidar"])
def test_bad_vary_is_one_line(bad):
    with pytest.raises(SystemExit, match=r"^error: --vary .*expected KIND:KEY=V1,V2,\.\.\. with KIND one of"):
        pretrain_gain.parse_vary(bad)


def test_run_job_reuses_a_finished_job_and_resumes_an_unfinished_one(tmp_path, monkeypatch):
    calls = []

    def fake_run(cmd, **kw):
        calls.append(cmd)
        (tmp_path / "job" / "metrics.json").write_text('{"last": {"val/x": 2.0}}')
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(pretrain_gain.subprocess, "run", fake_run)
    (tmp_path / "job").mkdir()
    metrics, wall = pretrain_gain.run_job("job", ["seed=1"], tmp_path / "job", lambda m: None)
    assert metrics == {"val/x": 2.0} and wall is not None
    assert calls[0][-1] == "resume=auto" and "seed=1" in calls[0]
    # validate_before_fit writes summary.json before the first step, with no end metrics: not finished, so resumed
    (tmp_path / "job" / "summary.json").write_text('{"start": {"val/x": 9.0}, "end": {}}')
    pretrain_gain.run_job("job", ["seed=1"], tmp_path / "job", lambda m: None)
    assert len(calls) == 2
    (tmp_path / "job" / "summary.json").write_text('{"start": {}, "end": {"val/x": 2.0}}')
    assert pretrain_gain.run_job("job", ["seed=1"], tmp_path / "job", lambda m: None) == ({"val/x": 2.0}, None)
    assert len(calls) == 2  # finished: not run again


def test_report_collates_finished_groups_only(tmp_path, capsys):
    """--report runs nothing and merges what earlier invocations finished (here: seg at 5 % only)."""
    for name, miou in (("pretrain_lidar_s0", None), ("seg_scratch_f5_s0", 0.30), ("seg_pretrained_f5_s0", 0.35),
                       ("seg_scratch_f10_s0", 0.31)):  # f10's pre-trained arm never finished
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text('{"start": {}, "end": {"val/loss": 1.0}}')
        last = {"val/depth_l1": 1.0} if miou is None else {"val/miou_devkit": miou, "val/loss": 1.0}
        (tmp_path / name / "metrics.json").write_text(json.dumps({"last": last}))
    (tmp_path / "seg_scratch_f5_s0.json").write_text('{"wall_s": 12.5}')
    out = tmp_path / "res"
    assert pretrain_gain.main(["--preset", "default", "--only", "seg", "--seeds", "0", "--fractions", "0.05", "0.1",
                               "--report", "--work-dir", str(tmp_path), "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert [(r["fraction"], r["metric"]) for r in res["rows"]] == [(0.05, "val/miou_devkit"), (0.05, "val/loss")]
    assert res["rows"][0]["diff_mean"] == pytest.approx(0.05) and res["job_wall_s"]["seg_scratch_f5_s0"] == 12.5
    assert "| LiDAR segmentation | 5 % | mIoU (LidarSegEval) |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no finished group"):
        pretrain_gain.main(["--preset", "default", "--only", "lidar_det", "--seeds", "0", "--report",
                            "--work-dir", str(tmp_path), "--out", str(out)])
