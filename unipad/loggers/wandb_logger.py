"""``logger=wandb``: Lightning's ``WandbLogger``, offline unless asked, and a one-line error without the package.

Offline runs need no account or network; ``wandb sync <run>/wandb/offline-run-*`` uploads them later.
"""
from __future__ import annotations

import importlib.util
from typing import Any


def wandb_logger(save_dir: str, project: str = "unipad", name: str | None = None, offline: bool = True,
                 **kwargs: Any):
    """A ``lightning.pytorch.loggers.WandbLogger`` writing under ``save_dir`` (``<save_dir>/wandb/``).

    Raises:
        ValueError: the ``wandb`` package is not installed (it is optional: ``pip install wandb``).
    """
    if importlib.util.find_spec("wandb") is None:
        raise ValueError("the wandb package is not installed (logger=wandb); pip install wandb (or the unipad[wandb] "
                         "extra), or choose logger=tensorboard, csv or none")
    from lightning.pytorch.loggers import WandbLogger

    return WandbLogger(save_dir=save_dir, project=project, name=name, offline=bool(offline), **kwargs)


__all__ = ["wandb_logger"]
