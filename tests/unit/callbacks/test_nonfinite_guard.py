"""The non-finite guard: NaN steps are skipped and counted, a run of them aborts, NaN weights never reach disk."""
from __future__ import annotations

import dataclasses

import lightning as L
import pytest
import torch
from unipad.callbacks.nonfinite_guard import NonFiniteGuard

from tests.conftest import add_trainer_callback
from unipad.app.run import EXIT_NONFINITE, guarded_train, train
from unipad.renderers.neus import NeuSRenderer

BASE = ["logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "checkpoint_every_n_steps=1",
        "trainer.enable_progress_bar=false", "trainer.max_epochs=5"]


class _Poison:
    """At chosen steps, make the rendered depth NaN (mode "loss": the loss terms are NaN) or leave it finite and
    make its gradient NaN (mode "grad": finite loss, NaN gradients in every parameter behind the renderer)."""

    def __init__(self, steps, mode="loss"):
        self.steps, self.mode, self.step = set(steps), mode, -1


@pytest.fixture
def poison(monkeypatch):
    state = _Poison(())
    real_forward = NeuSRenderer.forward

    def forward(self, volume, rays, *args, **kwargs):
        out = real_forward(self, volume, rays, *args, **kwargs)
        if self.training and state.step in state.steps:
            if state.mode == "loss":
                out = dataclasses.replace(out, depth=out.depth + float("nan"))
            else:
                out.depth.register_hook(lambda g: g * float("nan"))
        return out

    monkeypatch.setattr(NeuSRenderer, "forward", forward)
    return state


class StepTracker(L.Callback):
    """Publishes the global step to the poison, and snapshots weights / optimizer step around each batch."""

    def __init__(self, poison):
        self.poison, self.changed, self.adam_steps = poison, {}, {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.poison.step = trainer.global_step
        self._before = {k: v.detach().clone() for k, v in pl_module.state_dict().items() if v.is_floating_point()}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        step = trainer.global_step - 1
        after = pl_module.state_dict()
        self.changed[step] = any(not torch.equal(v, after[k]) for k, v in self._before.items() if "running" not in k
                                 and "num_batches" not in k)
        states = trainer.optimizers[0].state.values()
        self.adam_steps[step] = max((int(s["step"]) for s in states if "step" in s), default=0)


def _train_with(test_cfg, poison, monkeypatch, *overrides, runner=train):
    """train() with a StepTracker appended to the callbacks."""
    cfg = test_cfg(*BASE, *overrides)
    tracker = StepTracker(poison)
    add_trainer_callback(monkeypatch, tracker)
    return tracker, runner(cfg)


@pytest.mark.parametrize("mode", ["loss", "grad"])
def test_nan_step_is_skipped_counted_and_training_continues(test_cfg, tmp_path, poison, monkeypatch, mode, caplog):
    poison.steps, poison.mode = {1}, mode
    tracker, metrics = _train_with(test_cfg, poison, monkeypatch, "trainer.max_steps=3")
    assert tracker.changed == {0: True, 1: False, 2: True}  # the NaN step left every weight untouched
    assert tracker.adam_steps == {0: 1, 1: 1, 2: 2}  # ... and the optimizer state (AdamW step count) too
    assert metrics["train/skipped_steps"] == 1.0
    warned = [r.getMessage() for r in caplog.records if "skipped optimizer step" in r.getMessage()]
    assert len(warned) == 1 and "step 1 batch [syn-0-0000" in warned[0]
    assert ("non-finite loss term(s) ['total', 'depth']" if mode == "loss" else "non-finite gradients in [") \
        in warned[0]
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 3  # Lightning still counts the step (schedules and streams stay aligned)
    assert ckpt["callbacks"]["NonFiniteGuard"] == {"skipped_total": 1, "consecutive": 0}
    assert all(torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point())
    assert (tmp_path / "run" / "pretrained.pt").is_file()


def test_consecutive_nan_steps_abort_with_a_diagnostic(test_cfg, tmp_path, poison, monkeypatch, capsys):
    poison.steps = {0, 1, 2, 3}
    with pytest.raises(SystemExit) as e:
        _train_with(test_cfg, poison, monkeypatch, "trainer.max_steps=4", "guard.max_consecutive=2",
                    runner=guarded_train)
    assert e.value.code == EXIT_NONFINITE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith("error: training aborted: 2 consecutive steps with non-finite loss or gradients "
                           "(guard.max_consecutive=2); last at step 1 batch [syn-0-0000")
    assert line.endswith("non-finite loss term(s) ['total', 'depth']")  # the term is named
    assert not (tmp_path / "run" / "pretrained.pt").exists()  # no export of an aborted run
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert all(torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point())


def test_without_the_guard_nan_weights_never_reach_a_checkpoint(test_cfg, tmp_path, poison, monkeypatch):
    poison.steps, poison.mode = {1}, "grad"  # NaN gradients: AdamW writes NaN into the weights
    with pytest.raises(ValueError, match=r"checkpoint .*last\.ckpt: non-finite weights in .*refusing to write it"):
        _train_with(test_cfg, poison, monkeypatch, "trainer.max_steps=3", "callbacks.nonfinite_guard=null")
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 1  # the last good one is kept
    assert all(torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point())
    assert not (tmp_path / "run" / "pretrained.pt").exists()


def test_guard_arguments_are_checked():
    with pytest.raises(ValueError, match=r"guard.max_consecutive=0: expected an integer >= 1"):
        NonFiniteGuard(max_consecutive=0)

