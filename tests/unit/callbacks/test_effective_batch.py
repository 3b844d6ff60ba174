"""The effective-batch line: data.batch_size x processes x accumulation, and the warning when it differs."""
import logging
from types import SimpleNamespace

import pytest
from unipad.callbacks.effective_batch import EffectiveBatch


def _trainer(batch_size, world_size, accumulate):
    return SimpleNamespace(datamodule=SimpleNamespace(batch_size=batch_size), world_size=world_size,
                           accumulate_grad_batches=accumulate, train_dataloader=None)


def test_effective_batch_is_logged_and_a_different_total_warned(caplog):
    caplog.set_level(logging.INFO, logger="unipad")
    EffectiveBatch(expected=16).on_train_start(_trainer(4, 1, 4), None)  # one device, 4 accumulated batches
    assert "effective batch 16 = data.batch_size 4 x 1 process(es) x trainer.accumulate_grad_batches 4" in caplog.text
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    caplog.clear()
    EffectiveBatch(expected=16).on_train_start(_trainer(4, 4, 4), None)  # 4 GPUs that kept the accumulation
    assert "effective batch 64" in caplog.text
    (warning,) = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert "differs from the experiment's 16" in warning.getMessage()
    caplog.clear()
    loader_only = SimpleNamespace(datamodule=None, world_size=2, accumulate_grad_batches=1,
                                  train_dataloader=SimpleNamespace(batch_size=3))
    EffectiveBatch().on_train_start(loader_only, None)
    assert "effective batch 6 = data.batch_size 3 x 2 process(es)" in caplog.text
    with pytest.raises(ValueError, match="expected=0"):
        EffectiveBatch(expected=0)
