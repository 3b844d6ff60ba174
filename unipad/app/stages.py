"""Pre-train, then fine-tune, in one job: what an ablation row measures downstream.

A config with ``finetune: [override, ...]`` (a list of Hydra overrides, e.g.
``[task=segmentation, data.label_fraction=0.1]``) first runs itself (pre-training), then composes
the same primary config again with the job's own overrides, the ``finetune`` overrides on top, and

    pretrained=<run_dir>/pretrained.pt  paths.run_dir=<run_dir>/finetune  finetune=null

and runs that (a ``pretrained=...`` entry in the list replaces the first of those: ``pretrained=null``
gives the scratch baseline of an ablation row). The job folder then holds the pre-training outputs (``metrics.json`` ...) and a
``finetune/`` folder with the fine-tune's; ``sweeps/collate.py --stage finetune`` reads the latter.
``finetune: null`` (the default) is a single-stage run.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

log = logging.getLogger("unipad")

# compose(config_name, overrides) -> DictConfig
ComposeFn = Callable[[str, list[str]], DictConfig]


def _key(override: str) -> str:
    return override.partition("=")[0].lstrip("+~")


def finetune_overrides(
    job_overrides: Sequence[str], finetune: Sequence[str], run_dir: Path, export: Path, recipe: str | None = None
) -> list[str]:
    """The fine-tune stage's override list (later stages win: a job override of a key the
    ``finetune`` list also sets is dropped).

    ``recipe`` is the job's recipe name (``<task>_<modality>``). When the job was started with an
    experiment named after its recipe (``pretrain_lidar`` or ``paper_pretrain_lidar``) and the list changes
    the task or modality, the fine-tune gets the matching experiment (``paper_segmentation_lidar``), so an
    official-schedule pre-training is fine-tuned on the official schedule too.
    """
    stage = [str(o) for o in finetune]
    bad = [o for o in stage if "=" not in o]
    if bad:
        raise ValueError(f"finetune: entry {bad[0]!r} is not a Hydra override 'key=value'")
    experiment = next((o.partition("=")[2] for o in job_overrides if _key(o) == "experiment"), None)
    changed = {_key(o): o.partition("=")[2] for o in stage if _key(o) in ("task", "modality")}
    if recipe and experiment in (recipe, f"paper_{recipe}") and changed and "experiment" not in map(_key, stage):
        task, _, modality = recipe.partition("_")
        target = f"{changed.get('task', task)}_{changed.get('modality', modality)}"
        stage.append(f"experiment={'paper_' if experiment.startswith('paper_') else ''}{target}")
    fixed = [f"pretrained={export}", f"paths.run_dir={run_dir / 'finetune'}", "finetune=null"]
    own = {_key(o) for o in stage}
    fixed = [o for o in fixed if _key(o) not in own]  # e.g. `pretrained=null` in the list: a scratch baseline row
    # the pre-training's best-checkpoint metric names a pre-training metric: the fine-tune keeps it only when its
    # own list sets one
    taken = own | {_key(o) for o in fixed} | {"callbacks.best.monitor", "callbacks.best.mode"}
    return [o for o in job_overrides if _key(o) not in taken] + stage + fixed


def run_stages(
    cfg: DictConfig,
    train_fn: Callable[[DictConfig], dict[str, float]],
    compose_fn: ComposeFn,
    config_name: str,
    job_overrides: Sequence[str],
) -> dict[str, float]:
    """Run ``cfg`` with ``train_fn``; if ``cfg.finetune`` is set, compose and run the fine-tune stage.

    Returns the last stage's metrics (the fine-tune's when there is one).
    """
    stage = cfg.get("finetune")
    if stage is not None and not isinstance(stage, (list, ListConfig)):
        raise ValueError(f"finetune={stage!r}: expected a list of overrides, e.g. [task=segmentation]")
    if not stage:
        return train_fn(cfg)
    from unipad.app.run import export_path

    run_dir = Path(cfg.paths.run_dir)
    export = export_path(cfg)
    recipe = OmegaConf.select(cfg, "recipe.name")
    overrides = finetune_overrides(job_overrides, OmegaConf.to_container(stage), run_dir, export, recipe)
    # composed (and its recipe checked) before pre-training: a bad fine-tune list fails in seconds, not after hours
    stage_cfg = compose_fn(config_name, overrides)
    train_fn(cfg)
    if export is None or not export.is_file():
        raise ValueError(f"finetune: the pre-training stage wrote no export ({export}); callbacks.export must be enabled")
    log.info("fine-tune stage: %s", " ".join(overrides))
    return train_fn(stage_cfg)
