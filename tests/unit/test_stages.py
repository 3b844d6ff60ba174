from pathlib import Path

import pytest
from omegaconf import OmegaConf

from unipad.app.stages import finetune_overrides, run_stages


def test_finetune_overrides_later_stage_wins(tmp_path):
    out = finetune_overrides(["mask.ratio=0.3", "task=pretrain", "seed=1"], ["task=segmentation"], tmp_path,
                             tmp_path / "pretrained.pt")
    assert out == ["mask.ratio=0.3", "seed=1", "task=segmentation", f"pretrained={tmp_path / 'pretrained.pt'}",
                   f"paths.run_dir={tmp_path / 'finetune'}", "finetune=null"]
    scratch = finetune_overrides([], ["task=detection", "pretrained=null"], tmp_path, tmp_path / "p.pt")
    assert "pretrained=null" in scratch and not any(o.startswith("pretrained=/") for o in scratch)
    with pytest.raises(ValueError, match="'task' is not a Hydra override"):
        finetune_overrides([], ["task"], tmp_path, tmp_path / "p.pt")


def test_finetune_of_an_official_schedule_run_gets_the_official_fine_tune_recipe(tmp_path, test_cfg):
    out = finetune_overrides(["experiment=paper_pretrain_lidar"], ["task=segmentation"], tmp_path, tmp_path / "p.pt",
                             recipe="pretrain_lidar")
    assert "experiment=paper_segmentation_lidar" in out and "experiment=paper_pretrain_lidar" not in out
    plain = finetune_overrides(["experiment=pretrain_camera"], ["task=detection"], tmp_path, tmp_path / "p.pt",
                               recipe="pretrain_camera")
    assert "experiment=detection_camera" in plain and "experiment=pretrain_camera" not in plain
    kept = finetune_overrides(["experiment=gain/quick/seg"], ["data.label_fraction=0.5"], tmp_path, tmp_path / "p.pt",
                              recipe="segmentation_lidar")
    assert kept[0] == "experiment=gain/quick/seg"
    cfg = test_cfg(*[o for o in out if not o.startswith("paths.")])  # composes, with the official rates
    assert cfg.recipe.name == "segmentation_lidar" and cfg.recipe.schedule == "official"


def _cfg(tmp_path: Path, finetune):
    return OmegaConf.create({"finetune": finetune, "paths": {"run_dir": str(tmp_path)},
                             "callbacks": {"export": {"dirpath": str(tmp_path), "filename": "pretrained.pt"}}})


def test_run_stages_runs_the_finetune_with_the_export(tmp_path):
    calls = []

    def train_fn(cfg):
        calls.append(cfg)
        if len(calls) == 1:
            (tmp_path / "pretrained.pt").write_bytes(b"x")
        return {"stage": len(calls)}

    composed = []

    def compose_fn(name, overrides):
        composed.append((name, overrides))
        return OmegaConf.create({"finetune": None})

    out = run_stages(_cfg(tmp_path, ["task=segmentation"]), train_fn, compose_fn, "mask_ratio", ["mask.ratio=0.5"])
    assert out == {"stage": 2} and len(calls) == 2
    name, overrides = composed[0]
    assert name == "mask_ratio" and overrides[:2] == ["mask.ratio=0.5", "task=segmentation"]
    assert f"pretrained={tmp_path / 'pretrained.pt'}" in overrides

    single = []
    assert run_stages(_cfg(tmp_path, None), lambda c: single.append(c) or {"a": 1}, compose_fn, "train", []) == {"a": 1}
    assert len(single) == 1


def test_run_stages_refuses_a_missing_export_and_bad_lists(tmp_path):
    with pytest.raises(ValueError, match="wrote no export"):
        run_stages(_cfg(tmp_path, ["task=segmentation"]), lambda c: {}, lambda n, o: None, "train", [])
    trained = []

    def bad_compose(name, overrides):
        raise ValueError("recipe mismatch")

    with pytest.raises(ValueError, match="recipe mismatch"):  # the fine-tune is composed before pre-training runs
        run_stages(_cfg(tmp_path, ["task=segmentation"]), trained.append, bad_compose, "train", [])
    assert trained == []
    with pytest.raises(ValueError, match="expected a list of overrides"):
        run_stages(_cfg(tmp_path, "task=segmentation"), lambda c: {}, lambda n, o: None, "train", [])


def test_closing_lines_name_the_metric_wall_time_export_and_next_command(tmp_path):
    from omegaconf import OmegaConf

    from unipad.app.run import closing_lines

    cfg = OmegaConf.create({"optimized_metric": "val/loss_depth", "recipe": {"name": "pretrain_camera"},
                            "task": {"_target_": "unipad.tasks.pretrain.PretrainTask"},
                            "callbacks": {"export": {"dirpath": str(tmp_path), "filename": "pretrained.pt"}}})
    lines = closing_lines(cfg, {"val/loss_depth": 0.2}, {"val/loss_depth": 0.05}, 130.4)
    assert lines[0] == "val/loss_depth: 0.2 at start -> 0.05 at end; wall time 2 min 10 s"
    assert lines[1] == f"export: {tmp_path / 'pretrained.pt'}"
    assert lines[2].startswith(f"next: python train.py task=detection modality=camera pretrained={tmp_path}")
    cfg.task._target_ = "unipad.tasks.detection.DetectionTask"
    cfg.callbacks.export.filename = "finetuned.pt"
    assert closing_lines(cfg, {}, {}, 5.0)[0] == "val/loss_depth: - at start -> - at end; wall time 0 min 5 s"
    assert closing_lines(cfg, {}, {}, 5.0)[2].startswith("next: python eval.py ckpt=")
    cfg.callbacks.export = None
    assert len(closing_lines(cfg, {}, {}, 5.0)) == 1


def test_the_pretraining_best_checkpoint_metric_is_not_carried_into_the_finetune(tmp_path):
    job = ["callbacks.best.monitor=val/loss_depth", "callbacks.best.mode=min", "seed=1"]
    out = finetune_overrides(job, ["task=detection"], tmp_path, tmp_path / "p.pt")
    assert not [o for o in out if o.startswith("callbacks.best.")] and "seed=1" in out
    own = finetune_overrides(job, ["task=detection", "callbacks.best.monitor=val/NDS", "callbacks.best.mode=max"],
                             tmp_path, tmp_path / "p.pt")
    assert [o for o in own if o.startswith("callbacks.best.")] == ["callbacks.best.monitor=val/NDS",
                                                                   "callbacks.best.mode=max"]
