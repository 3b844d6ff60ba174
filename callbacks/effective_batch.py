"""At the start of training: log the effective batch = data.batch_size x devices (x nodes) x gradient accumulation.

The official recipes state their batch per GPU (LiDAR pre-training: 4 per GPU on 4 GPUs = 16); a run here
reaches the same total on one device with ``trainer.accumulate_grad_batches``. This line says which total a
run actually trains with, and warns when it differs from the one the experiment states (``expected``).
"""
from __future__ import annotations

import logging

import lightning as L
from lightning.pytorch.utilities import rank_zero_only

log = logging.getLogger("unipad")


def effective_batch(trainer: L.Trainer) -> tuple[int, int, int]:
    """(frames per device and step, processes = devices x nodes, accumulated batches) of a fitting trainer.

    The per-device batch is the data module's ``batch_size`` (every unipad data module has one), else the
    train loader's.
    """
    per_device = getattr(trainer.datamodule, "batch_size", None)
    if per_device is None:
        per_device = trainer.train_dataloader.batch_size
    return int(per_device), int(trainer.world_size), int(trainer.accumulate_grad_batches)


class EffectiveBatch(L.Callback):
    """Logs ``effective batch N = data.batch_size B x P process(es) x trainer.accumulate_grad_batches A``.

    Args:
        expected: the effective batch the experiment states (e.g. 16 for experiment=paper_pretrain_lidar), or
            None; a run with another total logs a warning naming the keys to change.
    """

    def __init__(self, expected: int | None = None):
        if expected is not None and int(expected) < 1:
            raise ValueError(f"expected={expected}: expected an effective batch >= 1 (or null)")
        self.expected = None if expected is None else int(expected)

    @rank_zero_only
    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        per_device, processes, accumulate = effective_batch(trainer)
        total = per_device * processes * accumulate
        log.info("effective batch %d = data.batch_size %d x %d process(es) x trainer.accumulate_grad_batches %d",
                 total, per_device, processes, accumulate)
        if self.expected is not None and total != self.expected:
            log.warning("effective batch %d differs from the experiment's %d: set data.batch_size x trainer.devices x "
                        "trainer.num_nodes x trainer.accumulate_grad_batches to %d (the learning rate assumes it)",
                        total, self.expected, self.expected)
