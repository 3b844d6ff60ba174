"""The progress line of runs without a progress bar: its format (known answers) and when a real Trainer logs it."""
from __future__ import annotations

import logging
import math
import re

import lightning as L
import pytest
import torch
from unipad.callbacks.progress_log import ProgressLog, format_duration, progress_line

from tests.conftest import compose_config

LINE = re.compile(r"^epoch (\d+)/(\d+) step (\d+)/(\d+) loss (\S+) lr (\S+) (\S+) s/step ETA (\S+)$")


@pytest.mark.parametrize(("seconds", "text"), [(0, "0s"), (59.9, "59s"), (60, "1m00s"), (754, "12m34s"),
                                               (3600, "1h00m"), (11100, "3h05m"), (2 * 86400 + 3 * 3600 + 59, "2d03h"),
                                               (math.nan, "-"), (math.inf, "-"), (-1, "-")])
def test_format_duration_known_answers(seconds, text):
    assert format_duration(seconds) == text


def test_progress_line_known_answer_and_missing_values():
    assert progress_line(1, 12, 40, 3000, torch.tensor(1.23449), 2e-4, 0.5) == \
        "epoch 1/12 step 40/3000 loss 1.234 lr 2.0e-04 0.50 s/step ETA 24m40s"  # 2960 steps x 0.5 s
    # missing loss and lr, unknown rate: dashes; no budget (inf / None total, no max_epochs): no totals, no ETA
    assert progress_line(2, -1, 5, math.inf, None, None, None) == "epoch 2 step 5 loss - lr - - s/step ETA -"
    assert progress_line(3, None, 7, None, "x", 1e-3, 0.5) == "epoch 3 step 7 loss - lr 1.0e-03 0.50 s/step ETA -"
    # non-finite values print as such, and the step past the estimate gives ETA 0s, not a negative time
    assert progress_line(1, 1, 9, 8, float("nan"), float("inf"), 1.0) == \
        "epoch 1/1 step 9/8 loss nan lr inf 1.00 s/step ETA 0s"


@pytest.mark.parametrize("bad", [-1, 1.5, "4", True])
def test_every_n_steps_is_checked(bad):
    with pytest.raises(ValueError, match=r"callbacks\.progress_log\.every_n_steps=.*expected an integer >= 0"):
        ProgressLog(every_n_steps=bad)


class _Tiny(L.LightningModule):
    """A linear regression that logs ``train/loss`` like the tasks do."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        loss = (self.lin(batch) ** 2).mean()
        self.log("train/loss", loss)
        return loss

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.05)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.randn(8, 2), batch_size=2)  # 4 steps per epoch


def _fit(bar: bool, every: int, caplog, **trainer_args) -> list[str]:
    trainer = L.Trainer(max_epochs=2, enable_progress_bar=bar, logger=False, enable_checkpointing=False,
                        enable_model_summary=False, callbacks=[ProgressLog(every)], **trainer_args)
    with caplog.at_level(logging.INFO, logger="unipad"):
        trainer.fit(_Tiny())
    return [r.getMessage() for r in caplog.records if r.name == "unipad" and "s/step" in r.getMessage()]


def test_logs_every_n_steps_when_the_bar_is_off(caplog):
    lines = _fit(False, 3, caplog)
    parsed = [LINE.match(line) for line in lines]
    assert all(parsed), lines
    # 8 steps over 2 epochs of 4: lines at steps 3 (epoch 1) and 6 (epoch 2), each of the run's 8
    assert [(m[1], m[2], m[3], m[4]) for m in parsed] == [("1", "2", "3", "8"), ("2", "2", "6", "8")]
    assert all(math.isfinite(float(m[5])) and float(m[6]) == 0.05 and float(m[7]) >= 0 for m in parsed)
    assert parsed[1][8] != "-"  # a known total and rate give an ETA


def test_counts_optimizer_steps_under_gradient_accumulation(caplog):
    lines = _fit(False, 1, caplog, accumulate_grad_batches=2)  # 4 batches per epoch = 2 optimizer steps
    assert [LINE.match(line)[3] for line in lines] == ["1", "2", "3", "4"]


def test_silent_when_the_bar_is_on_or_every_n_steps_is_zero(caplog):
    assert _fit(True, 1, caplog) == []
    assert _fit(False, 0, caplog) == []


def test_default_callbacks_wire_it_at_the_trainers_log_interval():
    cfg = compose_config(["preset=cpu"])
    assert cfg.callbacks.progress_log._target_ == "unipad.callbacks.progress_log.ProgressLog"
    assert cfg.callbacks.progress_log.every_n_steps == cfg.trainer.log_every_n_steps == 4
    cfg = compose_config(["preset=cpu", "callbacks.progress_log.every_n_steps=25"])
    assert cfg.callbacks.progress_log.every_n_steps == 25
