"""Hydra launcher configs: local (basic), parallel (joblib), slurm (submitit) compose; a real parallel multirun."""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from tests.conftest import CONF, ROOT


def _hydra_cfg(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["preset=test", *overrides], return_hydra_config=True)
    return cfg


@pytest.mark.parametrize(
    ("launcher", "target"),
    [
        ("local", "hydra._internal.core_plugins.basic_launcher.BasicLauncher"),
        ("parallel", "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"),
        ("slurm", "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"),
        ("submitit_slurm", "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"),  # the plugin's own
    ],
)
def test_launcher_composes(launcher, target):
    cfg = _hydra_cfg(f"hydra/launcher={launcher}")
    assert cfg.hydra.launcher._target_ == target
    assert cfg.hydra.runtime.choices["hydra/launcher"] == launcher


def test_parallel_launcher_keys():
    cfg = _hydra_cfg("hydra/launcher=parallel", "hydra.launcher.n_jobs=3")
    assert cfg.hydra.launcher.n_jobs == 3 and cfg.hydra.launcher.prefer == "processes"


def _sbatch_text(launcher_cfg, monkeypatch, tmp_path) -> str:
    """The sbatch file submitit would submit for these launcher keys (translated as hydra-submitit-launcher does)."""
    import submitit
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda n, *a, **k: f"/usr/bin/{n}" if n in ("srun", "sbatch") else
                        real_which(n, *a, **k))
    params = OmegaConf.to_container(launcher_cfg, resolve=True)
    params.pop("_target_")
    params["submitit_folder"] = str(tmp_path / ".submitit" / "%j")
    executor = submitit.AutoExecutor(cluster="slurm", folder=params.pop("submitit_folder"),
                                     slurm_max_num_timeout=params.pop("max_num_timeout"))
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    return executor._executor._make_submission_file_text("python train.py", "0")


def test_slurm_launcher_documented_keys_reach_sbatch(monkeypatch, tmp_path):
    cfg = _hydra_cfg(
        "hydra/launcher=slurm", "hydra.launcher.partition=gpu", "hydra.launcher.gpus_per_node=4",
        "hydra.launcher.nodes=2", "hydra.launcher.timeout_min=90", "hydra.launcher.account=proj42",
        "trainer=ddp", "trainer.devices=4", "trainer.num_nodes=2", "resume=auto",
    )
    launcher = cfg.hydra.launcher
    assert launcher.tasks_per_node == 4  # one rank per GPU follows gpus_per_node
    text = _sbatch_text(launcher, monkeypatch, tmp_path)
    for line in ("--partition=gpu", "--gpus-per-node=4", "--ntasks-per-node=4", "--nodes=2", "--time=90",
                 "--account=proj42", "--cpus-per-task=8", "--mem=64GB"):
        assert f"#SBATCH {line}\n" in text, line
    # the job side of the same command: DDP over 2 x 4 GPUs
    assert cfg.trainer.strategy._target_ == "lightning.pytorch.strategies.DDPStrategy"
    assert (cfg.trainer.devices, cfg.trainer.num_nodes, cfg.trainer.accelerator) == (4, 2, "gpu")


def test_ddp_trainer_configs_compose():
    cfg = _hydra_cfg("trainer=ddp_cpu")
    t = cfg.trainer
    assert (t.accelerator, t.devices, t.strategy.process_group_backend) == ("cpu", 2, "gloo")
    assert t.plugins[0]._target_ == "unipad.callbacks.checkpointing.AtomicCheckpointIO"  # inherited from default


@pytest.mark.slow
def test_parallel_local_multirun_two_jobs(tmp_path):
    sweep = tmp_path / "sweep"
    out = subprocess.run(
        [sys.executable, "train.py", "-m", "hydra/launcher=parallel", "hydra.launcher.n_jobs=2", "preset=test",
         "threads=1", "mask.ratio=0.5,0.8", "logger=none", "callbacks.render_maps=null", "validate_before_fit=false",
         "trainer.enable_progress_bar=false", f"hydra.sweep.dir={sweep}"],
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in out.stdout + out.stderr
    for job, ratio in (("0", 0.5), ("1", 0.8)):
        assert (sweep / job / "pretrained.pt").is_file()
        assert OmegaConf.load(sweep / job / "config.yaml").mask.ratio == ratio
