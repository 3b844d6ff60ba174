import pytest
from hydra.utils import instantiate

from tests.conftest import compose_config


def _task(tmp_path, *overrides):
    cfg = compose_config(["preset=test", *overrides], run_dir=tmp_path)
    return instantiate(cfg.task, run_config=None)


def test_backbone_lr_multiplier_groups(tmp_path):
    # 0.1 x for trained weights (a hand-off here; encoder.init=file|stage too), a single group on random ones
    random = _task(tmp_path, "modality=camera", "encoder=convnext_pico", "task.optimizer.lr=1e-3")
    assert [g.get("lr") for g in random.param_groups()] == [None]
    task = _task(tmp_path, "modality=camera", "encoder=convnext_pico", "task.optimizer.lr=1e-3",
                 "pretrained=RUN/pretrained.pt")
    groups = task.param_groups()
    backbone = {id(p) for p in task.branches["camera"].backbone.parameters()}
    slow = [g for g in groups if g.get("lr") == pytest.approx(1e-4)]
    assert len(slow) == 1 and {id(p) for p in slow[0]["params"]} == backbone
    rest = [p for g in groups if "lr" not in g for p in g["params"]]
    assert rest and not ({id(p) for p in rest} & backbone)


def test_unknown_lr_mult_prefix_fails(tmp_path):
    with pytest.raises(Exception, match="prefix 'branches.nope' matches no parameter"):
        _task(tmp_path, "++task.lr_mult={branches.nope:0.5}")


def test_export_parts_per_modality(tmp_path):
    assert set(_task(tmp_path).export_modules()) == {"lidar_encoder", "lidar_dense_encoder", "projection", "renderer"}
    fusion = _task(tmp_path, "modality=fusion", "encoder=convnext_pico")
    assert set(fusion.export_modules()) == {"lidar_encoder", "lidar_dense_encoder", "camera_encoder", "fpn",
                                              "view_transform", "projection", "renderer"}


@pytest.mark.parametrize("overrides", [(), ("modality=fusion", "encoder=convnext_pico", "fuser=concat")])
def test_the_export_holds_every_model_weight(tmp_path, overrides):
    """eval.py / predict.py rebuild a pre-training from its export alone: no weight may be left out."""
    from unipad.app.evaluate import uncovered_keys

    task = _task(tmp_path, *overrides)
    assert uncovered_keys(task, task.export_modules()) == []
    assert uncovered_keys(task, {k: v for k, v in task.export_modules().items() if k != "renderer"})
