"""Stage export: write ``pretrained.pt`` (the parts fine-tuning loads) at the end of training."""
from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only

from unipad.artifacts.export import export_pretrained, exported_step

log = logging.getLogger("unipad")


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

    def exported_step(self, trainer: L.Trainer) -> int | None:
        """The ``global_step`` the export on disk was written at (None: no readable export there)."""
        return exported_step(self.path(trainer))

    def write_missing(self, trainer: L.Trainer, pl_module: L.LightningModule, metrics: dict) -> Path | None:
        """Write the export of a run that stopped between its final checkpoint and its export.

        Called for a resumed run that had nothing left to train (``fit`` restored the checkpoint's weights
        into ``pl_module``). Writes when no export of ``trainer.global_step`` is on disk; ``metrics`` (the
        last validation's) are stored with the step. Returns the path written, None when it was there.
        """
        if not trainer.is_global_zero or self.exported_step(trainer) == trainer.global_step:
            return None
        path = export_pretrained(self.path(trainer), pl_module.export_modules(), pl_module.run_config,
                                 {**metrics, "global_step": trainer.global_step})
        rank_zero_info(f"exported parts {sorted(pl_module.export_modules())} to {path}")
        return path
