"""unipad: masked 3D volumetric differentiable-rendering pre-training for driving perception."""

__version__ = "0.1.0"


def _init_lr_mult(init: str | None, pretrained: str | None, mult: float) -> float:
    """``${unipad.init_lr_mult:${encoder.init},${pretrained},0.1}``: the recipes' reduced backbone learning rate
    applies to pre-trained weights only (an ``encoder.init`` file or stage, or a ``pretrained=`` hand-off); a
    randomly initialised backbone trains at the full rate (at 0.1 x its 1e-6 layer scales barely move)."""
    trained = (init not in (None, "random")) or (pretrained not in (None, "", "null"))
    return float(mult) if trained else 1.0


def _register_resolvers() -> None:
    """Config resolvers of conf/ (registered when the package is imported: every entry point imports it first)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("unipad.init_lr_mult"):
        OmegaConf.register_new_resolver("unipad.init_lr_mult", _init_lr_mult)



def _quiet_third_party() -> None:
    """Drop two lines of third-party noise from every run's log: Lightning's advertising tips ("Tip: For
    seamless cloud ...", logged at every Trainer construction) and Lightning's own use of torch's deprecated
    ``LeafSpec`` (a warning per run that no user can act on)."""
    import logging
    import warnings

    class _NoTips(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            return "Tip: For seamless cloud" not in str(record.msg)

    logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(_NoTips())
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)` is deprecated")


_register_resolvers()
_quiet_third_party()
