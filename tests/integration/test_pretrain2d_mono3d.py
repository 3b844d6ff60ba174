"""The FCOS3D-style 2D stage (experiment=pretrain2d_mono3d) at preset=test: it trains on its own world seed and its
export initialises a camera detector through encoder.init=stage, as every 2D stage's does."""
from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate

from tests.conftest import compose_config
from unipad.app.run import train
from unipad.artifacts.export import read_pretrained

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]
TERMS = ("cls", "centerness", "offset", "log_depth", "log_size", "yaw")


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """(metrics, export path) of one preset=test run."""
    run = tmp_path_factory.mktemp("mono3d")
    cfg = compose_config(["preset=test", "experiment=pretrain2d_mono3d", "encoder=convnext_pico", "logger=none",
                          "validate_before_fit=false"], run)
    return train(cfg), run / "pretrained.pt"


def test_mono3d_stage_trains_on_its_own_world_and_exports_the_2d_format(stage):
    metrics, export = stage
    for k in ("val/loss", *(f"val/loss_{t}" for t in TERMS)):
        assert k in metrics and torch.isfinite(torch.tensor(metrics[k])), k
    assert metrics["val/loss_cls"] > 0 and metrics["val/loss_log_depth"] > 0  # the val images hold boxes
    payload = read_pretrained(export)
    assert set(payload["parts"]) == {"camera_encoder", "pretext"}  # as pretrain2d_spark / pretrain2d_semantic
    assert payload["config"]["data"]["seed"] == 1001  # apart from the 3D runs (< 1000) and the 2D pool (1000)
    assert payload["config"]["task"]["_target_"].endswith("ImagePretrainTask")  # run.py's "next:" line


def test_mono3d_export_initialises_the_camera_detector(stage, tmp_path):
    _, export = stage
    det = compose_config(["preset=test", "task=detection", "modality=camera", "encoder=convnext_pico",
                          "encoder.init=stage", f"encoder.weights={export}"], tmp_path / "det")
    assert det.task.lr_mult["branches.camera.backbone"] == 0.1  # trained weights: the official 0.1 x
    backbone = instantiate(det.encoder)
    assert backbone.init == "stage"
    trained = read_pretrained(export)["parts"]["camera_encoder"]
    for k, v in backbone.state_dict().items():  # every tensor from the stage
        assert torch.equal(v, trained[k]), k
