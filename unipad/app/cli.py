"""What the tools beside ``train.py`` share (``eval.py``, ``predict.py``): argument split, logging, one-line errors.

Arguments are ``name=value`` for the tool's own names (``ckpt=``, ``out=``, ...); every other argument is a
config override (``key=value`` / ``group=option``) passed on to :mod:`unipad.app.evaluate`.
"""
from __future__ import annotations

import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig

from unipad.app.bad_input import EXIT_BAD_INPUT, bad_input_types, one_line_error
from unipad.errors import storage_error

LOG_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] %(message)s"


def compose_train(conf_dir: Path) -> Callable[[list[str]], DictConfig]:
    """compose(overrides) -> ``conf/train.yaml`` composed as ``python train.py <overrides>`` sees it (no hydra node)."""
    def compose(overrides: list[str]) -> DictConfig:
        from hydra import compose as hydra_compose
        from hydra import initialize_config_dir
        from hydra.core.global_hydra import GlobalHydra
        from hydra.errors import HydraException, MissingConfigException

        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
                return hydra_compose(config_name="train", overrides=list(overrides))
        except MissingConfigException as e:  # an unknown group option: name it and the options there are
            opts = sorted(getattr(e, "options", None) or [])
            raise ValueError(str(e).strip().splitlines()[0] + (f"; expected one of {', '.join(opts)}" if opts else "")) from None
        except HydraException as e:  # a malformed override, an unknown key
            raise ValueError(" ".join(str(e).strip().splitlines()[:2])) from None

    return compose


def split_args(tool: str, argv: Sequence[str], names: Sequence[str], required: Sequence[str]) -> tuple[dict, list[str]]:
    """({own name: value}, [overrides]); ``ValueError`` for a missing required name or an argument without '='."""
    own: dict[str, str] = {}
    rest: list[str] = []
    for arg in argv:
        key, eq, value = arg.partition("=")
        if not eq:
            raise ValueError(f"{tool}: argument {arg!r} is not name=value (names: {', '.join(names)}; "
                             "anything else is a config override key=value)")
        if key in names:
            own[key] = value
        else:
            rest.append(arg)
    missing = [n for n in required if not own.get(n)]
    if missing:
        raise ValueError(f"{tool}: {missing[0]}= is required, e.g. {missing[0]}=outputs/runs/NAME/checkpoints/last.ckpt")
    return own, rest


def parse_bool(name: str, value: str) -> bool:
    """``true``/``false`` (also 1/0, yes/no) or ``ValueError`` naming ``name``."""
    v = str(value).strip().lower()
    if v in ("true", "1", "yes"):
        return True
    if v in ("false", "0", "no"):
        return False
    raise ValueError(f"{name}={value}: expected true or false")


def parse_float(name: str, value: str | None) -> float | None:
    """A finite number (None stays None) or ``ValueError`` naming ``name``."""
    if value is None:
        return None
    try:
        out = float(value)
    except ValueError:
        out = math.nan
    if not math.isfinite(out):
        raise ValueError(f"{name}={value}: expected a finite number")
    return out


def _one_console_format() -> None:
    """Drop the stderr handler ``import lightning`` adds to its logger (its records reach the root's stdout
    handler in the tools' format). Imported here, after ``--help`` and the argument check, which need no Lightning."""
    import lightning  # noqa: F401  (adds the handler)

    for handler in list(logging.getLogger("lightning").handlers):
        if isinstance(handler, logging.StreamHandler) and getattr(handler, "stream", None) is sys.stderr:
            logging.getLogger("lightning").removeHandler(handler)


def run_tool(tool: str, argv: Sequence[str], job: Callable[[dict, list[str]], None], required: Sequence[str] = (),
             optional: Sequence[str] = (), usage: str = "") -> int:
    """Run ``job(own args, overrides)`` with console logging; bad input = one ``error:`` line, exit code 2."""
    if any(a in ("-h", "--help") for a in argv):
        print(usage or (sys.modules["__main__"].__doc__ or "").strip())
        return 0
    logging.basicConfig(level=logging.INFO, format=LOG_FORMAT, stream=sys.stdout, force=True)
    logging.captureWarnings(True)
    try:
        own, overrides = split_args(tool, argv, [*required, *optional], required)
        _one_console_format()
        job(own, overrides)
    except bad_input_types() as e:
        print(f"error: {one_line_error(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:  # out= on a read-only or full file system, a file on the way
        line = storage_error(e)
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


__all__ = ["compose_train", "parse_bool", "parse_float", "run_tool", "split_args"]
