"""Entry point: ``python train.py [group=option ...] [key=value ...]`` (Hydra; ``--help`` lists groups)."""
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, open_dict

from unipad.config_checks import check_recipe, check_recipe_overrides


def _compose_stage(config_name: str, overrides: list[str]) -> DictConfig:
    """A later stage's config (unipad/stages.py), its recipe checked as the command line's is."""
    cfg = hydra.compose(config_name=config_name, overrides=overrides, return_hydra_config=True)
    check_recipe(cfg, cfg.hydra.runtime.choices)
    with open_dict(cfg):
        del cfg["hydra"]
        cfg.command_line = list(overrides)
    return cfg


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    from unipad.run import guarded_train
    from unipad.stages import run_stages

    hc = HydraConfig.get()
    with open_dict(cfg):
        cfg.command_line = list(hc.overrides.task)  # stored with the run config: eval.py recomposes groups from it
    try:
        check_recipe(cfg, hc.runtime.choices)
        metrics = run_stages(cfg, guarded_train, _compose_stage, hc.job.config_name, list(hc.overrides.task))
    except ValueError as e:  # a recipe mismatch, a bad `finetune` list: one line, like every other bad input
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return metrics.get(cfg.get("optimized_metric", "val/loss"))


if __name__ == "__main__":
    try:  # before Hydra, whose answer to a missing recipe file is a multi-line "Could not find ..."
        check_recipe_overrides(sys.argv[1:], Path(__file__).resolve().parent / "conf")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    main()
