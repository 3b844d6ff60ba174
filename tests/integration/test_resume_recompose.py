"""One tiny real run: its best / per-epoch checkpoints scored by eval-all, its folder's command line recomposed for a
resume, and a resume with fewer frames per epoch that ends on its rebuilt schedule (it died with "Tried to step")."""
from __future__ import annotations

import importlib.util
import json
import shutil

import pytest
import torch
from omegaconf import open_dict

from tests.conftest import CONF, add_trainer_callback, compose_config
from tests.integration.test_resume import ROOT, CopyAt

pytestmark = pytest.mark.usefixtures("one_thread")

OVER = ["preset=test", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "threads=1",
        "callbacks.progress_log=null", "data.frames_per_scene=2", "trainer.max_steps=-1", "trainer.max_epochs=2",
        "checkpoint_every_n_steps=1", "callbacks.best.monitor=val/loss_depth", "callbacks.best.mode=min",
        "callbacks.epochs.every_n_epochs=2"]


def test_eval_all_recompose_and_a_resume_with_other_data(tmp_path, monkeypatch):
    from unipad.app import run as run_module
    from unipad.app.resume_args import resume_argv

    first, mid = tmp_path / "first", tmp_path / "step3.ckpt"
    cfg = compose_config(OVER, run_dir=first)
    with open_dict(cfg):
        cfg.command_line = [*OVER, f"paths.run_dir={first}"]  # as train.py stores it
    add_trainer_callback(monkeypatch, CopyAt(first / "checkpoints" / "last.ckpt", mid, step=3))
    run_module.train(cfg)
    monkeypatch.undo()

    # python eval.py ckpt=RUN/checkpoints/: every checkpoint in step order, each scoring what the run's own validation measured at that step
    history = {r["step"]: r["val/loss_depth"] for r in json.loads((first / "metrics.json").read_text())["history"]}
    spec = importlib.util.spec_from_file_location("eval_script", ROOT / "eval.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main([f"ckpt={first / 'checkpoints'}/", "threads=1"]) == 0
    rows = json.loads((first / "eval_checkpoints" / "checkpoints.json").read_text())["rows"]
    best = min(history, key=history.get)  # callbacks.best: the step with the lowest val/loss_depth
    files = [("epoch=1-step=4.ckpt", 4), ("last.ckpt", 4), ("best.ckpt", best)]  # every 2nd epoch kept
    assert [(r["file"], r["step"]) for r in rows] == sorted(files, key=lambda f: (f[1], f[0]))
    for r in rows:
        assert r["metrics"]["val/loss_depth"] == pytest.approx(history[r["step"]], rel=1e-5), r["file"]
    assert (first / "eval_checkpoints" / "last" / "metrics.json").is_file()

    # the real composition of the folder's stored line builds the checkpoint's model: no false refusal
    argv = resume_argv(["resume=auto", f"paths.run_dir={first}", "trainer.max_epochs=3"], CONF)
    assert argv == [*(o for o in OVER if o != "trainer.max_epochs=2"), "resume=auto", f"paths.run_dir={first}",
                    "trainer.max_epochs=3"]

    # resumed at step 3 (mid-epoch 1) with 1 frame per epoch: Lightning runs epoch 1 again (1 step), and the schedule
    # ends there (the estimate of 2 epochs x 1 step stopped it at step 3: "Tried to step 4 times")
    second = tmp_path / "second"
    (second / "checkpoints").mkdir(parents=True)
    shutil.copy(mid, second / "checkpoints" / "last.ckpt")
    more = [o for o in OVER if not o.startswith(("data.frames_per_scene", "callbacks."))]
    run_module.train(compose_config([*more, "data.frames_per_scene=1", "+trainer.limit_val_batches=0", "resume=auto"],
                                    run_dir=second))
    end = torch.load(second / "checkpoints" / "last.ckpt", weights_only=False)
    sched = end["lr_schedulers"][0]
    assert end["global_step"] == sched["last_epoch"] == sched["total_steps"] == 4
