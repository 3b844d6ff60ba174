"""benchmarks/camera.py: the pipeline's jobs compose, follow the official init order, and the report collates
the committed per-job results."""
import json
import sys

import pytest

from tests.conftest import ROOT, compose_with_init
from unipad.app.config_checks import check_config

sys.path.insert(0, str(ROOT / "benchmarks"))
import camera


@pytest.mark.parametrize("name", ["spark2d", "semantic2d", "mono3d2d", "pretrain_s1", "scratch_f0.05_s1",
                                  "unipad_f1.0_s2"])
def test_every_job_composes_and_passes_the_checks(name, tmp_path):
    overrides = camera.job_overrides(name, tmp_path)
    cfg = compose_with_init(overrides, run_dir=tmp_path)
    check_config(cfg)
    if name == "mono3d2d":  # Table 3's FCOS3D-style init: monocular 3D boxes on its own pool (world seed 1001)
        assert cfg.task._target_ == "unipad.tasks.pretrain2d_mono3d.Mono3DImagePretrainTask"
        assert cfg.data.seed == 1001 and cfg.encoder.init == "random" and cfg.pretrained is None
    if name.startswith("pretrain"):  # UniPAD pre-training starts from the SparK stage at 0.1 x backbone lr
        assert cfg.encoder.init == "stage" and cfg.encoder.weights.endswith("spark2d/pretrained.pt")
        assert cfg.task.lr_mult["branches.camera.backbone"] == 0.1 and cfg.seed == 1
        # protocol v3: the pool is the fine-tunes' 32 scenes, 10 epochs x 128 steps
        assert cfg.data.train_scenes == 32 and cfg.trainer.max_epochs == 10
    if name.startswith("scratch"):  # the scratch baseline from the supervised stand-in
        assert cfg.encoder.weights.endswith("semantic2d/pretrained.pt") and cfg.pretrained is None
        assert cfg.data.label_fraction == 0.05
    if name.startswith(("scratch", "unipad")):  # protocol v2: 32 labelled scenes, 1664 steps, both arms alike
        assert cfg.data.train_scenes == 32 and cfg.data.val_scenes == 4 and cfg.data.version == "v1.0-trainval"
    if name.endswith("f1.0_s2"):  # 100 %: 13 epochs of 128 steps, validated every 2
        assert cfg.trainer.max_epochs == 13 and cfg.trainer.check_val_every_n_epoch == 2
    if name.endswith("f0.05_s1"):  # v4, below 100 %: the same 1664 steps as a budget, validated every 256
        assert cfg.trainer.max_epochs == -1 and cfg.trainer.max_steps == 1664
        assert cfg.trainer.check_val_every_n_epoch is None and cfg.trainer.val_check_interval == 256
        # v5: the test world scores the best-validation-NDS checkpoint of both arms
        assert cfg.callbacks.best.monitor == "val/NDS" and cfg.callbacks.best.mode == "max"
        assert camera.scored_file(name) == "checkpoints/best.ckpt"
    if name.endswith("f1.0_s2"):  # ... and the 100 % arm its export, as before
        assert cfg.callbacks.best.monitor is None and camera.scored_file(name) == "finetuned.pt"
    if name.startswith("unipad"):
        assert cfg.pretrained.endswith("pretrain_s2/pretrained.pt") and cfg.encoder.init == "random"
    assert camera.depends_on(name) == {"spark2d": [], "semantic2d": [], "mono3d2d": [], "pretrain_s1": ["spark2d"],
                                       "scratch_f0.05_s1": ["semantic2d"], "unipad_f1.0_s2": ["pretrain_s2"]}[name]


def test_report_collates_means_and_paired_differences(tmp_path, monkeypatch):
    def res(**test):
        return {"test": {f"val/{k}": v for k, v in test.items()}}

    results = {"pretrain_s0": res(depth_abs_rel=0.2, depth_abs_rel_masked=0.3, rgb_psnr=20.0),
               "pretrain_s1": res(depth_abs_rel=0.4, depth_abs_rel_masked=0.5, rgb_psnr=22.0),
               "scratch_f1.0_s0": res(AP_car=0.3, mAP=0.1, NDS=0.2), "unipad_f1.0_s0": res(AP_car=0.4, mAP=0.2, NDS=0.25),
               "scratch_f1.0_s1": res(AP_car=0.1, mAP=0.1, NDS=0.3), "unipad_f1.0_s1": res(AP_car=0.2, mAP=0.2, NDS=0.2)}
    out = camera.report(results, tmp_path / "camera.json")
    assert json.loads((tmp_path / "camera.json").read_text()) == out
    assert out["pretrain"]["abs_rel"] == pytest.approx(0.3) and out["pretrain"]["psnr"] == pytest.approx(21.0)
    assert out["scratch_100"] == {"car_ap": pytest.approx(0.2), "map": pytest.approx(0.1), "nds": pytest.approx(0.25),
                                  "n_seeds": 2}
    assert out["gain_100"]["nds_diffs"] == pytest.approx([0.05, -0.1])


def test_test_seed_must_be_unused():
    with pytest.raises(SystemExit):
        camera.main(["--test-seed", "7", "--report-only"])


def test_report_bootstraps_the_pairs_with_per_scene_scores(tmp_path):
    def det(nds, scenes):
        return {"test": {"val/NDS": nds, "val/mAP": 0.0},
                "per_scene": {s: {"NDS": v, "mAP": 0.0} for s, v in zip(("a", "b"), scenes)}}

    results = {"scratch_f1.0_s0": {"test": {"val/NDS": 0.2}}, "unipad_f1.0_s0": det(0.3, (0.3, 0.3)),  # no scenes
               "scratch_f1.0_s1": det(0.2, (0.1, 0.3)), "unipad_f1.0_s1": det(0.3, (0.3, 0.3)),
               "scratch_f1.0_s2": det(0.2, (0.2, 0.2)), "unipad_f1.0_s2": det(0.25, (0.2, 0.3))}
    gain = camera.report(results, tmp_path / "camera.json")["gain_100"]
    assert gain["nds_diffs"] == pytest.approx([0.1, 0.1, 0.05])  # pooled, every pair
    assert gain["bootstrap_seeds"] == [1, 2] and gain["bootstrap_scenes"] == 2  # per scene: the pairs that have them
    # scene differences: seed 1 (+0.2, 0), seed 2 (0, +0.1) -> mean +0.075
    assert gain["bootstrap_NDS"]["mean_diff"] == pytest.approx(0.075)
    assert gain["bootstrap_NDS"]["replicate_diffs"] == pytest.approx([0.1, 0.05])
    lo, hi = gain["bootstrap_NDS"]["ci95"]
    assert 0 <= lo <= 0.075 <= hi <= 0.2


def test_run_all_keeps_the_dependency_order_and_the_parallel_limit(monkeypatch, tmp_path):
    import threading
    import time

    lock, active, log = threading.Lock(), [0], []

    def fake_run_job(name, work, test_seed, extra, parallel, results=None):
        with lock:
            active[0] += 1
            log.append(("start", name, active[0], tuple(extra), parallel))
        time.sleep(0.05)
        with lock:
            active[0] -= 1
            log.append(("end", name))
        if name == "scratch_f0.05_s1":
            raise SystemExit("error: boom")

    monkeypatch.setattr(camera, "run_job", fake_run_job)
    names = ["spark2d", "semantic2d", "pretrain_s0", "scratch_f1.0_s0", "unipad_f1.0_s0"]
    camera.run_all(names, tmp_path, 4242, ["threads=1"], parallel=2)
    starts = [e for e in log if e[0] == "start"]
    assert max(e[2] for e in starts) == 2 and all(e[3] == ("threads=1",) and e[4] == 2 for e in starts)
    order = [(e[0], e[1]) for e in log]
    assert order.index(("end", "spark2d")) < order.index(("start", "pretrain_s0"))
    assert order.index(("end", "pretrain_s0")) < order.index(("start", "unipad_f1.0_s0"))
    assert order.index(("end", "semantic2d")) < order.index(("start", "scratch_f1.0_s0"))
    # a failing job stops the run with its error, after the jobs already running finish
    with pytest.raises(SystemExit, match="boom"):
        camera.run_all(["scratch_f0.05_s1", "unipad_f1.0_s0"], tmp_path, 4242, [], parallel=2)


def test_report_has_the_grid_range_rows_beside_the_official_ones(tmp_path):
    def det(nds, nds_grid):
        return {"test": {"val/NDS": nds, "val/mAP": 0.1, "val/AP_car": 0.1},
                "test_grid_range": {"class_range_m": 32.0, "val/NDS": nds_grid, "val/mAP": 0.2, "val/AP_car": 0.3},
                "per_scene_grid_range": {"a": {"NDS": nds_grid, "mAP": 0.2}}}

    results = {"scratch_f1.0_s0": det(0.2, 0.25), "unipad_f1.0_s0": det(0.3, 0.4), "scratch_f1.0_s1": det(0.2, 0.3),
               "unipad_f1.0_s1": {"test": {"val/NDS": 0.25}}}  # scored before the grid rows existed
    out = camera.report(results, tmp_path / "camera.json")
    assert out["gain_100"]["nds_diffs"] == pytest.approx([0.1, 0.05])
    assert out["gain_100_grid_range"]["nds_diffs"] == pytest.approx([0.15])  # only the pair that has them
    assert out["gain_100_grid_range"]["bootstrap_seeds"] == [0]
    assert out["scratch_100_grid_range"]["car_ap"] == pytest.approx(0.3) and out["unipad_100_grid_range"]["n_seeds"] == 1


def test_a_recollated_job_names_its_weights_and_the_stage_it_started_from(tmp_path, monkeypatch):
    """A finished job is collated without training; its result carries the digest of its weights and of the export
    it started from (a re-run at another thread count gives other weights, so this is how a job names the stage run
    it read)."""
    import torch

    from unipad.artifacts.export import weights_digest, write_export

    monkeypatch.setattr(camera, "RESULTS", tmp_path / "results")
    work = tmp_path / "work"
    stage = write_export(work / "spark2d" / "pretrained.pt", {"camera_encoder": {"w": torch.ones(2)}}, None)
    job = work / "pretrain_s0"
    export = write_export(job / "pretrained.pt", {"camera_encoder": {"w": torch.zeros(2)}}, None)
    (job / "test").mkdir(parents=True)
    (job / "metrics.json").write_text(json.dumps({"train_s": 12.5, "last": {"val/loss": 1.0},
                                                  "history": [{"step": 8, "val/loss": 1.0, "lr": 0.1}]}))
    (job / "test" / "metrics.json").write_text(json.dumps({"step": 8, "metrics": {"val/depth_abs_rel": 0.2}}))
    res = camera.run_job("pretrain_s0", work, test_seed=4242)
    assert res["export_digest"] == weights_digest(export) != weights_digest(stage)
    assert res["init_digest"] == {"spark2d": weights_digest(stage)}
    assert res["train_s"] == 12.5 and res["curve"] == [{"step": 8, "val/loss": 1.0}] and res["test_step"] == 8
    assert json.loads((tmp_path / "results" / "pretrain_s0.json").read_text()) == res


def test_results_names_the_folder_a_recollation_writes(tmp_path):
    """``--results DIR``: the per-job JSON go there (re-runs kept apart from the collated ones), nowhere else."""
    import torch

    from unipad.artifacts.export import write_export

    work = tmp_path / "work"
    write_export(work / "spark2d" / "pretrained.pt", {"camera_encoder": {"w": torch.ones(2)}}, None)
    (work / "spark2d" / "metrics.json").write_text(json.dumps({"last": {"val/loss": 0.7}, "history": []}))
    collated = camera.RESULTS / "spark2d.json"
    before = collated.read_text()
    camera.main(["--work-dir", str(work), "--jobs", "spark2d", "--results", str(tmp_path / "rerun"),
                 "--out", str(tmp_path / "camera.json")])
    res = json.loads((tmp_path / "rerun" / "spark2d.json").read_text())
    assert res["job"] == "spark2d" and res["val"] == {"val/loss": 0.7} and len(res["export_digest"]) == 64
    assert collated.read_text() == before  # the collated stage's JSON is left alone
