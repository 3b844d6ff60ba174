"""A saved model of either kind, as ``eval.py`` / ``predict.py ckpt=...`` name it: read once, validated.

A Lightning checkpoint (:mod:`unipad.artifacts.checkpoint`) holds the task's whole ``state_dict``; an export
(:mod:`unipad.artifacts.export`: ``pretrained.pt``, ``finetuned.pt``) holds named parts. Both hold the resolved run
config (``unipad_config`` / ``config``) the model is rebuilt from.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from unipad.artifacts.checkpoint import check_finite, read_torch_file
from unipad.artifacts.export import check_export
from unipad.artifacts.run_folder import upgrade_run_config


@dataclass
class SavedModel:
    """A saved model as read from disk.

    Attributes:
        path: the file.
        kind: ``checkpoint`` (Lightning ``.ckpt``: ``weights`` = the task's state_dict) or ``export``
            (``pretrained.pt`` / ``finetuned.pt``: ``weights`` = {part name: state_dict}).
        config: the resolved run config it was trained with.
        step: the global step it was saved at (None when unknown).
    """

    path: Path
    kind: str
    config: dict
    weights: dict
    step: int | None


def read_saved(path: str | os.PathLike) -> SavedModel:
    """Read a ``.ckpt`` or an export; one-line ``ValueError`` / ``FileNotFoundError`` naming ``ckpt=`` (also for
    NaN/Inf weights, with the part and the first keys)."""
    path = Path(path)
    obj = read_torch_file(path, "ckpt")
    if isinstance(obj, dict) and "state_dict" in obj:
        kind, config, weights, step = "checkpoint", obj.get("unipad_config"), obj["state_dict"], obj.get("global_step")
        check_finite(weights, f"ckpt={path}")
    elif isinstance(obj, dict) and "parts" in obj:
        payload = check_export(obj, path, key="ckpt")
        kind, config, weights = "export", payload.get("config"), payload["parts"]
        step = (payload.get("metrics") or {}).get("global_step")
    else:
        raise ValueError(f"ckpt={path}: neither a Lightning checkpoint ('state_dict') nor a unipad export ('parts')")
    if isinstance(config, dict) and "merged_from" in config:
        raise ValueError(f"ckpt={path}: a merged export (unipad.artifacts.merge_exports) has no single model to rebuild; "
                         "fine-tune it, then evaluate the fine-tune's finetuned.pt")
    if not isinstance(config, dict) or "task" not in config:
        raise ValueError(f"ckpt={path}: holds no unipad run config (written by another tool?); expected a .ckpt or "
                         "export written by unipad's train.py")
    return SavedModel(path, kind, upgrade_run_config(config), weights, None if step is None else int(step))


__all__ = ["SavedModel", "read_saved"]
