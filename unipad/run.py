"""``train(cfg)``: build everything from the composed Hydra config and fit.

Tests call this directly with a composed config; ``train.py`` is a thin Hydra wrapper.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from unipad.config_checks import check_config

log = logging.getLogger("unipad")


def _scalar_metrics(metrics: dict) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items() if (torch.is_tensor(v) and v.numel() == 1) or isinstance(v, (int, float))}


def train(cfg: DictConfig) -> dict[str, float]:
    """Run one job described by ``cfg`` and return its final validation metrics.

    Writes into ``cfg.paths.run_dir``: checkpoints, TensorBoard logs, render PNGs,
    ``metrics.json``, ``pretrained.pt`` (pre-training) and ``config.yaml``.
    """
    check_config(cfg)
    run_dir = Path(cfg.paths.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    datamodule = instantiate(cfg.data)
    task = instantiate(cfg.task, run_config=resolved)
    callbacks = [instantiate(c) for c in cfg.callbacks.values() if c is not None]
    loggers = [instantiate(c) for c in (cfg.logger or {}).values() if c is not None]
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)

    start = {}
    if cfg.get("validate_before_fit", False):
        start = _scalar_metrics(trainer.validate(task, datamodule=datamodule, verbose=False)[0])
    trainer.fit(task, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    final = _scalar_metrics(trainer.callback_metrics)
    if trainer.is_global_zero:
        summary = {"start": start, "end": {k: v for k, v in final.items() if k.startswith("val/")}}
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        if start and "val/loss_depth" in start and "val/loss_depth" in final:
            log.info(
                "val/loss_depth: %.4f at start -> %.4f at end (val/depth_l1 %.3f m -> %.3f m)",
                start["val/loss_depth"], final["val/loss_depth"], start.get("val/depth_l1", float("nan")),
                final.get("val/depth_l1", float("nan")),
            )
        log.info("run folder: %s", os.path.abspath(run_dir))
    return final


def guarded_train(cfg: DictConfig) -> dict[str, float]:
    """``train`` for the command line: bad input ends with one ``error:`` line and exit code 2."""
    import sys

    from hydra.errors import InstantiationException

    try:
        return train(cfg)
    except InstantiationException as e:
        cause = e.__cause__
        if isinstance(cause, (ValueError, FileNotFoundError)):
            print(f"error: {cause}", file=sys.stderr)
            raise SystemExit(2) from None
        raise
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
