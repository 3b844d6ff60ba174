"""Entry point: ``python train.py [group=option ...] [key=value ...]`` (Hydra; ``--help`` lists groups)."""
import hydra
from omegaconf import DictConfig


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from unipad.run import guarded_train

    metrics = guarded_train(cfg)
    return metrics.get(cfg.get("optimized_metric", "val/loss"))


if __name__ == "__main__":
    main()
