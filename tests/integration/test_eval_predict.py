"""eval.py / predict.py on real runs of the test preset: a saved model, rebuilt from its stored config, gives the
training run's own final validation numbers; predictions and pictures are written per frame."""
from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from omegaconf import open_dict

from tests.conftest import ROOT, compose_config
from unipad.app.evaluate import evaluate, saved_run_config
from unipad.app.predict import predict
from unipad.app.run import train
from unipad.artifacts.saved import read_saved

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]
QUICK = ["preset=test", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "threads=1"]


def _close(a: dict, b: dict, keys) -> None:
    for k in keys:
        assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-6), k


def test_pretraining_export_and_checkpoint_evaluate_to_the_runs_final_numbers(tmp_path):
    run = tmp_path / "pre"
    final = train(compose_config(QUICK, run_dir=run))
    keys = ["val/loss", "val/loss_depth", "val/depth_abs_rel", "val/depth_abs_rel_masked"]
    from_export = evaluate(run / "pretrained.pt")
    _close(from_export, final, keys)
    out = run / "eval_pretrained" / "metrics.json"
    saved = json.loads(out.read_text())
    assert saved["kind"] == "export" and saved["step"] == 2 and saved["metrics"]["val/loss"] == from_export["val/loss"]
    from_ckpt = evaluate(run / "checkpoints" / "last.ckpt", out=tmp_path / "ev")
    _close(from_ckpt, final, keys)
    assert (tmp_path / "ev" / "metrics.json").is_file() and not (run / "eval_last").exists()
    # render predictions: arrays and panels of camera 0
    files = predict(run / "pretrained.pt", ["data.val_frames_per_scene=2"], frames="all")
    names = sorted(p.name for p in files)
    assert names == ["syn-0-10000_frame000_depth.png", "syn-0-10000_frame000_render.npz",
                     "syn-0-10000_frame001_depth.png", "syn-0-10000_frame001_render.npz"]
    arrays = np.load(next(p for p in files if p.suffix == ".npz"))
    assert arrays["depth"].shape == arrays["gt"].shape and np.isfinite(arrays["depth"]).all()
    assert arrays["masked"].any() and arrays["has_gt"].any()


def test_a_pretext_export_evaluates_to_its_final_numbers_and_predict_refuses_it(tmp_path):
    run = tmp_path / "occ"
    final = train(compose_config([*QUICK, "pretext=occupancy"], run_dir=run))
    _close(evaluate(run / "pretrained.pt"), final, ["val/loss", "val/loss_occupancy", "val/occupancy_acc"])
    with pytest.raises(ValueError, match=r"another objective than rendering \(its pretext: OccupancyPretext\) has no "
                                         r"renderer to draw depth with; score it with eval.py"):
        predict(run / "pretrained.pt", frames="0")


def test_detection_finetune_evaluates_and_predicts_boxes_and_the_world(tmp_path):
    run = tmp_path / "det"
    final = train(compose_config([*QUICK, "task=detection"], run_dir=run))
    _close(evaluate(run / "finetuned.pt"), final, ["val/loss", "val/loss_heatmap", "val/loss_bbox"])
    files = predict(run / "finetuned.pt", ["data.val_frames_per_scene=2"], frames="1", score=0.0, world=True)
    boxes = json.loads(next(p for p in files if p.name.endswith("_boxes.json")).read_text())
    assert boxes["sample_token"] == "syn-0-10000_frame001" and boxes["score_threshold"] == 0.0
    assert boxes["boxes"] and {"translation", "size", "rotation", "velocity", "detection_name",
                               "detection_score"} <= set(boxes["boxes"][0])
    assert boxes["boxes_global"] and len(boxes["boxes_global"]) == len(boxes["boxes"])
    world = run / "predict_finetuned" / "world" / "syn-0-10000_frame001_index.json"
    index = json.loads(world.read_text())
    assert len(index["boxes"]) == len(boxes["ground_truth"])  # the same frame: the same ground truth
    for suffix in ("bev.png", "pred_boxes.ply", "overlay.ply"):
        assert (run / "predict_finetuned" / f"syn-0-10000_frame001_{suffix}").is_file()


def test_segmentation_finetune_evaluates_and_predicts_point_labels(tmp_path):
    run = tmp_path / "seg"
    final = train(compose_config([*QUICK, "task=segmentation"], run_dir=run))
    _close(evaluate(run / "finetuned.pt"), final, ["val/loss", "val/miou"])
    _close(evaluate(run / "checkpoints" / "last.ckpt", out=tmp_path / "ck"), final, ["val/loss", "val/miou"])
    files = predict(run / "finetuned.pt")
    labels = np.load(next(p for p in files if p.suffix == ".npz"))
    assert labels["pred"].shape == labels["gt"].shape == (len(labels["points"]),)
    assert labels["pred"].min() >= 1 and labels["pred"].max() <= 16 and labels["gt"].max() <= 16
    assert next(p for p in files if p.name.endswith("_seg.png")).stat().st_size > 0


def test_devkit_scored_detection_eval_matches_training(tmp_path):
    """Detection on the synthetic world exported as nuScenes: eval.py writes the devkit results and NDS again."""
    run = tmp_path / "det"
    final = train(compose_config([*QUICK, "task=detection", "data=synthetic_nuscenes", "data.frames_per_scene=1"],
                                 run_dir=run))
    metrics = evaluate(run / "finetuned.pt")
    _close(metrics, final, ["val/NDS", "val/mAP", "val/loss"])
    assert list((run / "eval_finetuned" / "detection").glob("results_*.json"))
    assert list((run / "eval_finetuned" / "detection").rglob("metrics_summary.json"))


def test_cli_eval_recomposes_a_group_from_the_stored_command_line_and_refuses_bad_input(tmp_path, capsys, tool_logging):
    run = tmp_path / "cli"
    cfg = compose_config(QUICK, run_dir=run)
    with open_dict(cfg):
        cfg.command_line = list(QUICK)  # what train.py stores: the command line's overrides (Hydra's task overrides)
    train(cfg)
    saved = read_saved(run / "pretrained.pt")
    assert "preset=test" in saved.config["command_line"]

    def cli(*args):
        return subprocess.run([sys.executable, "eval.py", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=600, check=False)

    ok = cli(f"ckpt={run / 'pretrained.pt'}", f"out={tmp_path / 'e'}", "data.val_frames_per_scene=2", "threads=1")
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "val/depth_abs_rel" in json.loads((tmp_path / "e" / "metrics.json").read_text())["metrics"]
    bad = cli("out=x")  # the real process: exit code 2, one line
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert bad.stderr.startswith("error: eval: ckpt= is required"), bad.stderr
    # the rest through eval.py's main in this process (the same run_tool; no interpreter start per case)
    spec = importlib.util.spec_from_file_location("eval_script", ROOT / "eval.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    capsys.readouterr()
    for args, message in [
        ((f"ckpt={run / 'pretrained.pt'}", "data=nuscenes"), r"^error: data\.root: a value is required"),
        ((f"ckpt={run / 'pretrained.pt'}", "encoder.channels=[1,2]"), r"^error: ckpt=.*change the model .*encoder"),
        ((f"ckpt={run / 'pretrained.pt'}", "data.nokey=1"), r"^error: data\.nokey: not a key"),
        ((f"ckpt={run / 'config.yaml'}",), r"^error: ckpt=.*truncated or corrupt"),
    ]:
        rc, err = script.main(list(args)), capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1, (args, err[-1500:])
        assert re.search(message, err), (args, err)


def test_saved_run_config_redirects_the_run_folder_and_drops_the_handoff(tmp_path):
    cfg = compose_config(["preset=test", "task=segmentation", "pretrained=/somewhere/pretrained.pt"],
                         run_dir=tmp_path / "old")
    from omegaconf import OmegaConf

    from unipad.artifacts.saved import SavedModel

    saved = SavedModel(tmp_path / "x.pt", "export", OmegaConf.to_container(cfg, resolve=True), {}, None)
    new = saved_run_config(saved, ["data.batch_size=2"], tmp_path / "new")
    assert new.paths.run_dir == str(tmp_path / "new")
    assert new.task.evaluator.results_dir == str(tmp_path / "new" / "lidarseg_results")
    assert new.trainer.default_root_dir == str(tmp_path / "new")
    assert new.task.pretrained is None and new.data.batch_size == 2
    with pytest.raises(ValueError, match="stores no command line"):
        saved_run_config(saved, ["data=nuscenes"], tmp_path / "new")


def test_groups_without_a_node_recompose_the_run_and_must_keep_its_model(tmp_path):
    """eval.py ckpt=... preset=test (the run's own preset) or modality=lidar is accepted (it was refused as "not a
    key of the run config"); a preset that builds another model is refused naming the keys."""
    from omegaconf import OmegaConf

    from unipad.app.cli import compose_train
    from unipad.artifacts.saved import SavedModel

    line = ["preset=test", "task=detection"]
    cfg = compose_config(line, run_dir=tmp_path / "old")
    stored = {**OmegaConf.to_container(cfg, resolve=True), "command_line": line}
    saved = SavedModel(tmp_path / "x.pt", "export", stored, {}, None)
    compose = compose_train(ROOT / "conf")
    same = saved_run_config(saved, ["preset=test", "modality=lidar", "data.batch_size=2"], tmp_path / "new", compose)
    assert same.data.batch_size == 2 and same.paths.run_dir == str(tmp_path / "new")
    assert OmegaConf.to_container(same.grid) == stored["grid"] and list(same.command_line) == line
    with pytest.raises(ValueError, match=r"the overrides change the model it was trained with \(dense3d"):
        saved_run_config(saved, ["preset=cpu"], tmp_path / "new", compose)
    with pytest.raises(ValueError, match=r"^In 'train': Could not find 'preset/tst/"):
        saved_run_config(saved, ["preset=tst"], tmp_path / "new", compose)


def test_an_export_without_a_model_part_is_refused(tmp_path):
    """An export of an older unipad (no renderer part) cannot be evaluated: the field would be random."""
    run = tmp_path / "pre"
    train(compose_config(QUICK, run_dir=run))
    payload = torch.load(run / "pretrained.pt", weights_only=False)
    del payload["parts"]["renderer"]
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(ValueError, match=r"the model's \['renderer'\] would stay at their random initial weights"):
        evaluate(tmp_path / "old.pt")
    (tmp_path / "a_file").write_text("")  # out= an existing file: one line before any work (eval and predict)
    with pytest.raises(ValueError, match=r"^out=.*a_file: .*a_file is a file, not a folder; expected a writable"):
        evaluate(run / "pretrained.pt", out=tmp_path / "a_file")
