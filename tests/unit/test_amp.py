"""Mixed precision (CPU bf16): the encoders run under autocast, the render head in float32, losses finite."""
from __future__ import annotations

import math

import pytest
import torch

from unipad.app.run import train
from unipad.necks.projection import VolumeProjection
from unipad.renderers.neus import NeuSRenderer

FAST = ["logger=none", "callbacks.render_maps=null", "validate_before_fit=false", "trainer.enable_progress_bar=false",
        "trainer.precision=bf16-mixed", "trainer.max_steps=2"]


@pytest.fixture
def dtypes(monkeypatch):
    """Record, per training call, the projection's output dtype and what the renderer sees and returns."""
    seen: dict[str, set] = {"projection": set(), "render_in": set(), "render_out": set(), "render_autocast": set()}
    real_neck, real_render = VolumeProjection.forward, NeuSRenderer.forward

    def neck(self, volume, *a, **k):
        out = real_neck(self, volume, *a, **k)
        seen["projection"].add(out.features.dtype)
        return out

    def render(self, volume, rays, *a, **k):
        out = real_render(self, volume, rays, *a, **k)
        if self.training:
            seen["render_in"].add(volume.features.dtype)
            seen["render_autocast"].add(torch.is_autocast_enabled("cpu"))
            seen["render_out"].update({out.depth.dtype, out.weights.dtype} | ({out.rgb.dtype} if out.rgb is not None
                                                                                 else set()))
        return out

    monkeypatch.setattr(VolumeProjection, "forward", neck)
    monkeypatch.setattr(NeuSRenderer, "forward", render)
    return seen


def _check(metrics, seen):
    assert torch.bfloat16 in seen["projection"]  # autocast is on around the encoders and the neck
    assert seen["render_in"] == {torch.float32}  # the volume is cast to float32 for the render head
    assert seen["render_autocast"] == {False}  # and autocast is off inside it
    assert seen["render_out"] == {torch.float32}
    for key in ("train/loss", "train/loss_depth", "val/loss_depth"):
        assert math.isfinite(metrics[key]), key


def test_bf16_mixed_camera_pretraining(test_cfg, dtypes):
    metrics = train(test_cfg("modality=camera", "encoder=convnext_pico", *FAST))
    _check(metrics, dtypes)
    assert math.isfinite(metrics["train/loss_rgb"])


def test_bf16_mixed_lidar_pretraining(test_cfg, dtypes):
    metrics = train(test_cfg(*FAST))
    _check(metrics, dtypes)


def test_bf16_mixed_fusion_detection_with_the_uvtr_head(test_cfg):
    """The fine-tunes under bf16: the LSS lift (its float32 kernels), the sparse encoder, the UVTR head's float32
    codes and the depth-net loss in one two-step run."""
    metrics = train(test_cfg("task=detection", "modality=fusion", "encoder=convnext_pico", "head=uvtr",
                             "logger=none", "validate_before_fit=false", "trainer.enable_progress_bar=false",
                             "trainer.precision=bf16-mixed", "trainer.max_steps=2"))
    for key in ("train/loss", "val/loss"):
        assert math.isfinite(metrics[key]), key
