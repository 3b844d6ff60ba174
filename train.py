"""Entry point: ``python train.py [group=option ...] [key=value ...]`` (Hydra; ``--help`` lists groups)."""
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, open_dict

from unipad.app.config_checks import check_recipe, check_recipe_overrides


def _compose_stage(config_name: str, overrides: list[str]) -> DictConfig:
    """A later stage's config (unipad/app/stages.py), its recipe checked as the command line's is."""
    cfg = hydra.compose(config_name=config_name, overrides=overrides, return_hydra_config=True)
    check_recipe(cfg, cfg.hydra.runtime.choices, overrides)
    with open_dict(cfg):
        del cfg["hydra"]
        cfg.command_line = list(overrides)
    return cfg


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from unipad.app.config_checks import check_config
    from unipad.sweeps.sweep_job import run_sweep_job

    hc = HydraConfig.get()
    with open_dict(cfg):
        cfg.command_line = list(hc.overrides.task)  # stored with the run config: eval.py recomposes groups from it
    stages: list[DictConfig] = []  # the fine-tune stage's config, when run_stages composes one

    def compose(config_name: str, overrides: list[str]) -> DictConfig:
        stages.append(_compose_stage(config_name, overrides))
        return stages[-1]

    def run() -> tuple[str, str, float | None]:  # (last stage, its optimized metric, the metric's last value)
        check_recipe(cfg, hc.runtime.choices, list(hc.overrides.task))
        check_config(cfg)  # before Lightning's import (~4 s): a bad value is answered at once (train() checks again)
        from unipad.app.run import guarded_train
        from unipad.app.stages import run_stages

        metrics = run_stages(cfg, guarded_train, compose, hc.job.config_name, list(hc.overrides.task))
        metric = (stages[-1] if stages else cfg).get("optimized_metric", "val/loss")
        return ("finetune" if stages else "pretrain"), metric, metrics.get(metric)

    if hc.mode == RunMode.MULTIRUN:  # a failing job becomes a failed result (job_status.json); the sweep goes on
        return run_sweep_job(Path(hc.runtime.output_dir), run)
    folder = Path(hc.runtime.output_dir)
    fresh = not (folder / "config.yaml").exists()  # not a run that started before (a resume keeps its folder)
    try:
        try:
            return run()[2]
        except ValueError as e:  # a recipe mismatch, a bad `finetune` list: one line, like every other bad input
            print(f"error: {e}", file=sys.stderr)
            raise SystemExit(2) from None
    except SystemExit as stop:
        if stop.code == 2 and fresh:  # refused at its start: no stub folder (.hydra/, train.log) is left behind
            from unipad.artifacts.run_folder import remove_stub

            remove_stub(folder)
        raise


if __name__ == "__main__":
    from unipad.app.resume_args import resume_argv, run_dir_argv

    try:  # before Hydra: it rewrites a resumed folder's .hydra/ and answers a missing recipe file in many lines
        sys.argv[1:] = run_dir_argv(sys.argv[1:])  # paths.run_dir alone: Hydra's log goes there too
        sys.argv[1:] = resume_argv(sys.argv[1:], Path(__file__).resolve().parent / "conf")  # resume=auto: recompose
        check_recipe_overrides(sys.argv[1:], Path(__file__).resolve().parent / "conf")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    main()
