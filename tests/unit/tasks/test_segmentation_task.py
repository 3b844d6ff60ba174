"""SegmentationTask: construction from the shared branch config, hand-off loading, forward, errors."""
from __future__ import annotations

import pytest
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from unipad.artifacts.checkpoint import atomic_torch_save, export_pretrained, read_pretrained
from unipad.data.collate import collate_frames
from unipad.tasks.segmentation import SegmentationTask

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread


def _task(test_cfg, *overrides: str) -> SegmentationTask:
    return instantiate(test_cfg("task=segmentation", *overrides).task)


def test_builds_from_the_lidar_branch_and_predicts_every_point(test_cfg):
    cfg = test_cfg("task=segmentation", "data.cache_dir=null")
    assert cfg.branches.lidar.mask is None and cfg.callbacks.render_maps is None
    assert cfg.optimized_metric == "val/miou"
    task = instantiate(cfg.task)
    assert isinstance(task, SegmentationTask) and task.handoff_report is None
    assert task.input_grid == instantiate(cfg.encoder).input_grid
    assert set(task.export_modules()) == {"lidar_encoder", "seg_decoder", "seg_head"}
    bns = [m for m in task.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert bns and all(m.momentum == cfg.task.bn_momentum for m in bns)
    dm = instantiate(cfg.data)
    dm.setup()
    frame = dm.train_set[0]
    batch = collate_frames([frame, frame])
    logits = task(batch.points, batch.points_batch, batch.batch_size)
    assert logits.shape == (batch.points.shape[0], 16)
    target = task.targets(batch)
    assert target.min() >= -1 and target.max() <= 15
    total, terms = task.losses(logits, target)
    assert set(terms) == {"ce", "lovasz"} and torch.isfinite(total)
    # the encoder is the exported part: same parameter names as in pre-training's lidar_encoder
    enc_keys = set(instantiate(cfg.encoder).state_dict())
    assert set(task.export_modules()["lidar_encoder"].state_dict()) == enc_keys


def test_pretrained_encoder_is_loaded_exactly(test_cfg, tmp_path):
    src = instantiate(test_cfg().encoder)
    with torch.no_grad():
        for p in src.parameters():
            p.add_(torch.randn_like(p))
    path = export_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": src, "projection": torch.nn.Linear(2, 2)},
                             config={})
    task = _task(test_cfg, f"pretrained={path}")
    assert task.handoff_report.loaded == ["lidar_encoder"]
    assert task.handoff_report.missing == {"lidar_encoder": []}
    loaded = task.unet.encoder.state_dict()
    for k, v in read_pretrained(path)["parts"]["lidar_encoder"].items():
        assert torch.equal(loaded[k], v), k
    with pytest.raises(InstantiationException, match="unknown part 'projection'"):
        _task(test_cfg, f"pretrained={path}", "pretrained_parts=[projection]")


def test_missing_key_fails_unless_not_strict(test_cfg, tmp_path):
    src = instantiate(test_cfg().encoder)
    path = export_pretrained(tmp_path / "pretrained.pt", {"lidar_encoder": src}, config={})
    payload = read_pretrained(path)
    dropped = "stem.0.weight"
    del payload["parts"]["lidar_encoder"][dropped]
    atomic_torch_save(payload, path)
    with pytest.raises(InstantiationException) as err:
        _task(test_cfg, f"pretrained={path}")
    assert isinstance(err.value.__cause__, ValueError) and "missing" in str(err.value.__cause__)
    assert "pretrained_strict=false" in str(err.value.__cause__)
    task = _task(test_cfg, f"pretrained={path}", "pretrained_strict=false")
    assert task.handoff_report.missing == {"lidar_encoder": [dropped]}
    for k, v in payload["parts"]["lidar_encoder"].items():
        assert torch.equal(task.unet.encoder.state_dict()[k], v), k


def test_bad_settings_fail_naming_the_key(test_cfg):
    base = test_cfg("task=segmentation")
    cases = [
        ("branches.lidar.mask", base.mask, "branches.lidar.mask: expected null"),  # a forgotten `mask: null`
        ("class_weighting", "inverse_freq", "class_weighting='inverse_freq'"),
        ("loss_weights", {"ce": 1.0, "dice": 1.0}, "unknown term"),
        ("loss_weights", {"ce": 0.0, "lovasz": 0.0}, "one of them > 0"),
        ("lr_mult", {"unet.encoderx": 0.1}, "matches no parameter"),
        ("num_classes", 17, "num_classes=17"),
        ("bn_momentum", 0.0, "bn_momentum=0.0"),
    ]
    for key, value, match in cases:
        cfg = base.copy()
        OmegaConf.set_struct(cfg, False)
        OmegaConf.update(cfg.task, key, value, merge=False)
        with pytest.raises(InstantiationException) as err:
            instantiate(cfg.task)
        assert isinstance(err.value.__cause__, ValueError) and match in str(err.value.__cause__), key


def test_needs_a_lidar_branch(test_cfg):
    cfg = test_cfg("task=segmentation")
    with pytest.raises(ValueError, match="needs a 'lidar' branch"):
        SegmentationTask(branches={}, optimizer=instantiate(cfg.task.optimizer))


def test_label_fraction_subset_is_the_same_for_scratch_and_pretrained(test_cfg, tmp_path):
    """The subset is chosen by the data layer from (frames, fraction, data seed) only."""
    common = ["task=segmentation", "data.label_fraction=0.5", "data.train_scenes=3", "data.frames_per_scene=4"]
    subsets = []
    for extra in ([], [f"pretrained={tmp_path / 'pretrained.pt'}"], ["task.class_weighting=inverse_sqrt_frequency"]):
        dm = instantiate(test_cfg(*common, *extra).data)
        dm.setup()
        subsets.append(list(dm.train_set.indices))
    assert subsets[0] == subsets[1] == subsets[2] and len(subsets[0]) == 6
    dm = instantiate(test_cfg(*common[:-3], "data.label_fraction=0.2", *common[2:]).data)
    dm.setup()
    assert set(dm.train_set.indices) < set(subsets[0])  # nested: the 0.2 frames are among the 0.5 frames


def test_devkit_predictions_are_the_keyframe_points_and_their_count_is_checked(test_cfg, tmp_path):
    """Sweep points (time lag > 0) carry no lidarseg label: only keyframe points are written, and a frame whose
    keyframe count differs from its label file (e.g. a point-range filter dropped some) stops with one line."""
    from types import SimpleNamespace

    from unipad.types import SensorBatch

    task = _task(test_cfg)
    (tmp_path / "lidarseg").mkdir()
    (tmp_path / "lidarseg" / "a.bin").write_bytes(b"\0" * 3)  # 3 labels, one byte each
    written = {}
    task._nusc = SimpleNamespace(dataroot=str(tmp_path), get=lambda table, tok: {"filename": "lidarseg/a.bin"})
    task._devkit = {"writer": SimpleNamespace(write=lambda tok, lab: written.__setitem__(tok, lab.tolist()))}
    pts = torch.zeros(5, 6)
    pts[[1, 3], 4] = 0.05  # rows 1 and 3 are sweep points
    batch = SensorBatch(points=pts, points_batch=torch.zeros(5, dtype=torch.long),
                        meta=[{"lidar_token": "tok", "sample_token": "s0"}])
    task._write_predictions(batch, torch.tensor([7, 8, 9, 10, 11]))
    assert written == {"tok": [7, 9, 11]}
    pts[4, 4] = 0.05  # now only 2 keyframe points for 3 labels
    with pytest.raises(ValueError, match="sample s0: 2 keyframe points in the batch, but its lidarseg file has 3"):
        task._write_predictions(batch, torch.tensor([7, 8, 9, 10, 11]))


def test_the_finetuned_export_holds_every_model_weight(test_cfg):
    """eval.py / predict.py rebuild a segmentation fine-tune from finetuned.pt alone (class weights only weigh the loss)."""
    from unipad.app.evaluate import uncovered_keys

    task = _task(test_cfg)
    assert uncovered_keys(task, task.export_modules()) == []
