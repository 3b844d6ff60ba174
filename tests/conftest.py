"""Shared fixtures: compose the real Hydra config with ``preset=test`` into a temp folder."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf, open_dict

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# Under pytest-xdist (`make test` runs one worker per core) each worker gets one intra-op thread, so the
# workers do not oversubscribe the cores; a plain `pytest` run uses up to two.
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else min(2, os.cpu_count() or 1))


@contextlib.contextmanager
def torch_threads(n: int):
    """Run the block with ``n`` torch intra-op threads, then restore the previous count."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@pytest.fixture
def one_thread():
    """One intra-op thread for the test: small sparse matmuls and convs run several times faster than with
    two on a shared 2-core machine. Modules use it as ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    with torch_threads(1):
        yield


@pytest.fixture
def tool_logging():
    """For a test that calls a script's ``main`` in-process (``run_tool`` re-configures the root logger onto the
    current ``sys.stdout``, capsys' stream, closed when the test ends): afterwards the root logger's handlers and
    level are what they were, so later tests in the worker do not log into a closed stream."""
    import logging

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    captured = logging._warnings_showwarning is not None  # logging.captureWarnings(True) in effect
    yield
    for h in root.handlers:
        if h not in handlers:
            h.close()
    root.handlers[:] = handlers
    root.setLevel(level)
    logging.captureWarnings(captured)


def add_trainer_callback(monkeypatch, callback) -> None:
    """Make ``unipad.app.run`` put ``callback`` first on the Trainer it instantiates (to observe a real run)."""
    import lightning as L

    from unipad.app import run

    real = run.instantiate

    def instantiate(node, *args, **kwargs):
        obj = real(node, *args, **kwargs)
        if isinstance(obj, L.Trainer):
            obj.callbacks.insert(0, callback)
        return obj

    monkeypatch.setattr(run, "instantiate", instantiate)


def compose_config(overrides: list[str], run_dir: Path | None = None, config_name: str = "train", config_dir: Path = CONF,
                   with_choices: bool = False):
    """The composed run config, as ``python train.py <overrides>`` would see it (without the hydra node);
    ``with_choices``: (config, Hydra's group choices, e.g. {"experiment": "pretrain_lidar", "preset": "cpu"})."""
    GlobalHydra.instance().clear()
    extra = [f"paths.run_dir={run_dir}", f"paths.output_dir={run_dir}"] if run_dir is not None else []
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        cfg = compose(config_name=config_name, overrides=list(overrides) + extra, return_hydra_config=with_choices)
    if not with_choices:
        return cfg
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg, choices


# a frozen ConvNeXt stem needs trained weights (config_checks refuses a random one): the configs that freeze stages
# (the paper's camera and fusion presets) are composed with a named ImageNet-style file, as their users run them
OFFICIAL_INIT = ["encoder.init=file", "encoder.weights=convnext_small_1k.pth"]


def compose_with_init(overrides: list[str], run_dir: Path | None = None, with_choices: bool = False):
    """``compose_config``, adding ``OFFICIAL_INIT`` where the composed encoder freezes stages."""
    out = compose_config(overrides, run_dir=run_dir, with_choices=with_choices)
    cfg = out[0] if with_choices else out
    if int((cfg.get("encoder") or {}).get("frozen_stages", -1)) >= 0:
        out = compose_config(list(overrides) + OFFICIAL_INIT, run_dir=run_dir, with_choices=with_choices)
    return out


@pytest.fixture
def test_cfg(tmp_path):
    """``preset=test`` config writing into ``tmp_path``; call with extra overrides."""

    def make(*overrides: str):
        return compose_config(["preset=test", *overrides], run_dir=tmp_path / "run")

    return make
