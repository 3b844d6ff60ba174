"""MetricsFile: one row per validation, and the training wall time summed over the invocations of a resumed run."""
from __future__ import annotations

import json
from types import SimpleNamespace

import torch
from unipad.callbacks import metrics_file
from unipad.callbacks.metrics_file import MetricsFile


class Clock:
    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _trainer(root, step: int, loss: float = 1.0):
    return SimpleNamespace(sanity_checking=False, callback_metrics={"val/loss": torch.tensor(loss), "train/x": torch.tensor(2.0)},
                           current_epoch=0, global_step=step, default_root_dir=str(root))


def test_train_s_is_summed_over_a_resume_and_written_with_each_validation(tmp_path, monkeypatch):
    clock = Clock(100.0)
    monkeypatch.setattr(metrics_file.time, "perf_counter", clock)
    first = MetricsFile()
    assert first.train_s() == 0.0  # before training starts
    first.on_train_start(None, None)
    clock.t = 130.0
    first.on_validation_end(_trainer(tmp_path, step=4), None)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["train_s"] == 30.0 and saved["last"] == {"val/loss": 1.0, "epoch": 0, "step": 4}
    clock.t = 145.0
    state = first.state_dict()  # the checkpoint, at 45 s of training; the process is then killed
    assert state["train_s"] == 45.0

    clock.t = 900.0  # a new invocation, much later: the gap is not training time
    second = MetricsFile()
    second.load_state_dict(state)
    second.on_train_start(None, None)
    clock.t = 910.0
    second.on_validation_end(_trainer(tmp_path, step=8, loss=0.5), None)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["train_s"] == 55.0 and [r["step"] for r in saved["history"]] == [4, 8]


def test_train_end_writes_the_time_after_the_last_validation_only_when_training_went_on(tmp_path, monkeypatch):
    clock = Clock(0.0)
    monkeypatch.setattr(metrics_file.time, "perf_counter", clock)
    cb = MetricsFile()
    cb.on_train_start(None, None)
    cb.on_train_end(_trainer(tmp_path, step=3), None)
    assert not (tmp_path / "metrics.json").exists()  # never validated: no file
    clock.t = 10.0
    cb.on_validation_end(_trainer(tmp_path, step=4), None)
    clock.t = 12.0
    cb.on_train_end(_trainer(tmp_path, step=4), None)  # the last step validated: the file stays as written
    assert json.loads((tmp_path / "metrics.json").read_text())["train_s"] == 10.0
    clock.t = 20.0
    cb.on_train_end(_trainer(tmp_path, step=6), None)  # two more steps after the last validation
    assert json.loads((tmp_path / "metrics.json").read_text())["train_s"] == 20.0


def test_a_checkpoint_from_before_train_s_resumes_at_zero():
    cb = MetricsFile()
    cb.load_state_dict({"history": [{"val/loss": 1.0, "epoch": 0, "step": 2}]})
    assert cb.train_s() == 0.0 and len(cb.history) == 1
