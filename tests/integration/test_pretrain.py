"""Real runs of the pre-training job on the synthetic test preset."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2
import pytest
import torch
from hydra.utils import instantiate
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from tests.conftest import ROOT, compose_config
from unipad.app.run import train
from unipad.artifacts.export import read_pretrained
from unipad.artifacts.handoff import load_pretrained
from unipad.plotting.render_panels import OUTLINE

pytestmark = pytest.mark.slow


def test_train_end_to_end_and_export_loads(test_cfg, tmp_path):
    cfg = test_cfg()
    metrics = train(cfg)
    run = tmp_path / "run"
    for key in ("val/loss_depth", "val/depth_l1", "val/depth_abs_rel", "val/depth_l1_masked", "val/depth_l1_visible"):
        assert key in metrics and torch.isfinite(torch.tensor(metrics[key])), key
    assert (run / "checkpoints" / "last.ckpt").is_file()
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["unipad_config"]["grid"]["voxel_size"] == list(cfg.grid.voxel_size)
    assert list((run / "renders").glob("depth_epoch*.png"))
    panel = cv2.imread(str(max((run / "renders").glob("depth_epoch*.png"))))[..., ::-1]
    assert panel.shape[1] >= 3 * 352 and (panel == OUTLINE).all(-1).any()  # readable size, masked input outlined
    assert list((run / "tb").rglob("events.out.tfevents.*"))
    tb = EventAccumulator(str(next((run / "tb").rglob("events.out.tfevents.*")).parent))
    assert tb.Reload().Images("render/depth")[-1].width == panel.shape[1]  # the same panel in TensorBoard
    history = json.loads((run / "metrics.json").read_text())["history"]
    assert len(history) >= 1 and "val/loss_depth" in history[-1]
    summary = json.loads((run / "summary.json").read_text())
    assert "val/loss_depth" in summary["start"] and "val/loss_depth" in summary["end"]

    # the export loads into a freshly built encoder with no missing keys, and equals the trained weights
    payload = read_pretrained(run / "pretrained.pt")
    parts = {"lidar_encoder": "encoder", "lidar_dense_encoder": "dense", "projection": None}
    assert set(payload["parts"]) == {*parts, "renderer"}  # the renderer too: the export alone can be evaluated
    fresh = {"lidar_encoder": instantiate(cfg.encoder), "lidar_dense_encoder": instantiate(cfg.dense3d),
             "projection": instantiate(cfg.neck)}
    report = load_pretrained(run / "pretrained.pt", fresh)
    assert report.missing == {p: [] for p in parts} and report.unexpected == {p: [] for p in parts}
    for part, attr in parts.items():
        if attr is None:
            continue
        prefix = f"branches.lidar.{attr}."
        trained = {k[len(prefix):]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}
        for k, v in fresh[part].state_dict().items():
            assert torch.equal(v, trained[k]), (part, k)

    # benchmarks/eval_rays.py re-scores the checkpoint: on the run's own (camera) rays it reproduces the
    # validation abs-rel; on LiDAR-origin rays it scores the same model on another ray set
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import eval_rays

    assert eval_rays.main([str(run), "--rays", "camera", "lidar"]) == 0
    scores = json.loads((run / "eval_rays.json").read_text())
    assert scores["camera"]["abs_rel_all"] == pytest.approx(metrics["val/depth_abs_rel"], rel=1e-4)
    assert 0 < scores["lidar"]["abs_rel_all"] < 10 and scores["lidar"]["rays"] > 0
    assert sum(b["share"] for b in scores["camera"]["bins"]) == pytest.approx(1.0)


def test_validation_depth_loss_drops(test_cfg, tmp_path):
    """A short run must cut the validation depth loss (held-out scene) well below its start."""
    cfg = test_cfg(
        "trainer.max_steps=60",
        "trainer.max_epochs=60",
        "callbacks.render_maps=null",
        "logger=none",
        "scheduler.max_lr=5e-3",
    )
    train(cfg)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    start, end = summary["start"]["val/loss_depth"], summary["end"]["val/loss_depth"]
    assert end < 0.6 * start, (start, end)


def _cli(*args: str, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "train.py", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_cli_help_cfg_and_bad_value(tmp_path):
    out = _cli("--help")
    assert out.returncode == 0 and "renderer: gaussian, neus, neus_official, unisurf, volsdf" in out.stdout
    folders = sorted(p.name for p in (ROOT / "conf" / "preset").iterdir() if p.is_dir())
    named = __import__("re").search(r"Sizes: preset=([a-z |]+) \(default cpu\)", out.stdout)
    assert named and sorted(named.group(1).split(" | ")) == folders == ["cpu", "paper", "test"], out.stdout[:600]
    out = _cli("modality=lidar", "renderer=neus", "--cfg", "job")
    assert out.returncode == 0 and "NeuSRenderer" in out.stdout and "LidarVoxelEncoder" in out.stdout
    out = _cli("preset=test", "mask.ratio=1.5", f"hydra.run.dir={tmp_path / 'bad'}")
    assert out.returncode == 2
    assert out.stderr.strip() == "error: mask.ratio=1.5: expected a value in (0, 1)"
    assert not (tmp_path / "bad" / "pretrained.pt").exists()
    out = _cli("renderer=foo", "--cfg", "job")
    assert out.returncode != 0
    assert out.stderr.splitlines()[0] == "In 'train': Could not find 'renderer/foo'"


def test_cli_logs_one_metrics_line_per_validation_and_real_hparams(tmp_path):
    """train.log: one "validation at epoch E, step S: ..." line per validation, no line twice; hparams.yaml = config."""
    import re

    import yaml

    run = tmp_path / "run"
    out = _cli("preset=test", f"hydra.run.dir={run}", f"paths.run_dir={run}")
    assert out.returncode == 0, out.stderr[-2000:]
    log = (run / "train.log").read_text().splitlines()
    metrics = json.loads((run / "metrics.json").read_text())
    history = metrics["history"]
    assert metrics["train_s"] > 0  # the training wall time (seconds)
    lines = [ln for ln in log if "][unipad][INFO] validation at epoch" in ln]
    assert len(lines) == len(history) == 2
    for ln, row in zip(lines, history):
        assert f"validation at epoch {row['epoch']}, step {row['step']}: " in ln
        assert f"val/depth_l1 {row['val/depth_l1']:.4g}" in ln
    messages = [re.sub(r"^\[[^]]*\]", "", ln) for ln in log if ln.startswith("[")]  # without the timestamp
    assert len(messages) == len(set(messages)), [m for m in messages if messages.count(m) > 1][:3]
    for logger in ("tb", "csv"):
        hp = yaml.safe_load((run / logger / "hparams.yaml").read_text())
        assert hp["seed"] == 0 and hp["renderer"]["_target_"] == "unipad.renderers.neus.NeuSRenderer"
    assert "Epoch 0" not in out.stdout and "\r" not in out.stdout  # redirected: no progress bar (auto)


def test_logger_csv_writes_csv_only(tmp_path):
    from unipad.app.run import train

    cfg = compose_config(["preset=test", "logger=csv", "callbacks.render_maps=null"], run_dir=tmp_path / "run")
    train(cfg)
    assert (tmp_path / "run" / "csv" / "metrics.csv").is_file() and not (tmp_path / "run" / "tb").exists()


def test_one_trainer_per_run(tmp_path, monkeypatch):
    """The task is built without the run config passing through instantiate (which built a second Trainer)."""
    import lightning as L

    from unipad.app.run import train

    built = []
    init = L.Trainer.__init__

    def count(self, *args, **kwargs):
        built.append(1)
        init(self, *args, **kwargs)

    monkeypatch.setattr(L.Trainer, "__init__", count)
    train(compose_config(["preset=test", "logger=none", "callbacks.render_maps=null"], run_dir=tmp_path / "run"))
    assert len(built) == 1
