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


def _callbacks_of_this_checkout() -> None:
    """Run from a source checkout, ``unipad.callbacks`` is that checkout's own top-level ``callbacks/`` folder.

    An editable install maps ``unipad.callbacks`` to the checkout it was installed from, so a second checkout (a
    git worktree running a study) used with the same environment would otherwise import its own ``unipad`` and the
    other checkout's callbacks: code of two versions in one run. An installed package (``callbacks/`` inside it) and
    a package not in a checkout are left to the normal import."""
    import importlib.util
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    folder = here.parent / "callbacks"
    if (here / "callbacks").exists() or not (here.parent / "pyproject.toml").is_file() or not (
            folder / "__init__.py").is_file():
        return

    class _ThisCheckout:  # a meta-path finder for the one name; its submodules are found in ``folder``
        @staticmethod
        def find_spec(name, path=None, target=None):
            if name != "unipad.callbacks":
                return None
            return importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                          submodule_search_locations=[str(folder)])

    sys.meta_path.insert(0, _ThisCheckout())


_register_resolvers()
_quiet_third_party()
_callbacks_of_this_checkout()
