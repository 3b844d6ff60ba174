"""Stage export: write ``pretrained.pt`` (the parts fine-tuning loads) at the end of training."""
from __future__ import annotations

from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only

from unipad.checkpoint import export_pretrained


class StageExport(L.Callback):
    """Export ``pl_module.export_modules()`` with the resolved config, atomically.

    Args:
        filename: file name inside ``dirpath``.
        dirpath: output folder; default the trainer's log dir (the run folder).
        every_n_epochs: also export after every n-th training epoch (0 = only at the end).
    """

    def __init__(self, filename: str = "pretrained.pt", dirpath: str | None = None, every_n_epochs: int = 0):
        self.filename = filename
        self.dirpath = dirpath
        self.every_n_epochs = int(every_n_epochs)

    def path(self, trainer: L.Trainer) -> Path:
        return Path(self.dirpath or trainer.default_root_dir) / self.filename

    @rank_zero_only
    def _export(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        metrics["global_step"] = trainer.global_step
        path = export_pretrained(self.path(trainer), pl_module.export_modules(), pl_module.run_config, metrics)
        rank_zero_info(f"exported parts {sorted(pl_module.export_modules())} to {path}")

    def on_train_epoch_end(self, trainer, pl_module):
        if self.every_n_epochs and (trainer.current_epoch + 1) % self.every_n_epochs == 0:
            self._export(trainer, pl_module)

    def on_train_end(self, trainer, pl_module):
        self._export(trainer, pl_module)
