"""SegmentationTask: construction from the shared branch config, hand-off loading, forward, errors."""
from __future__ import annotations

import pytest
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from unipad.artifacts.checkpoint import atomic_torch_save
from unipad.artifacts.export import export_pretrained, read_pretrained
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


def test_the_finetuned_export_holds_every_model_weight(test_cfg):
    """eval.py / predict.py rebuild a segmentation fine-tune from finetuned.pt alone (class weights only weigh the loss)."""
    from unipad.app.evaluate import uncovered_keys

    task = _task(test_cfg)
    assert uncovered_keys(task, task.export_modules()) == []


def test_the_unet_is_handed_in_and_the_state_dict_stays_that_of_the_default(test_cfg):
    """A partial U-Net gets the lidar branch's encoder: same keys and (same seed) same weights as the default, so
    checkpoints of either load into the other; a built one is used as given; anything else fails naming the key."""
    import functools

    from unipad.callbacks.pictures import SegmentationPicture

    from unipad.encoders.spunet import SparseUNet

    cfg = test_cfg("task=segmentation")
    torch.manual_seed(0)
    default = instantiate(cfg.task)
    torch.manual_seed(0)
    handed = instantiate(cfg.task, unet=functools.partial(SparseUNet, decoder_channels=None, decoder_blocks=1))
    a, b = default.state_dict(), handed.state_dict()
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    branches = instantiate(cfg.branches)
    unet = SparseUNet(branches["lidar"].encoder, decoder_blocks=2)
    built = instantiate(cfg.task, branches=branches, unet=unet, pictures={"seg": None})
    assert built.unet is unet and built.export_modules()["lidar_encoder"] is branches["lidar"].encoder
    assert built.configure_callbacks() == []
    (pic,) = default.configure_callbacks()  # the config's picture, at its period
    assert isinstance(pic, SegmentationPicture) and pic.every_n_epochs == cfg.task.pictures.seg.every_n_epochs
    with pytest.raises(InstantiationException) as err:
        instantiate(cfg.task, unet=torch.nn.Linear(2, 2))
    assert "task.unet: expected an encoders.spunet.SparseUNet" in str(err.value.__cause__)


def test_the_point_head_is_handed_in(test_cfg):
    """The config's head partial gets the U-Net's width and the class count (its options reach the module); the
    default (None) is the config's default head, key for key; anything else fails naming the key."""
    from unipad.heads.segmentation import PointSegHead

    cfg = test_cfg("task=segmentation", "task.head.hidden_channels=8", "task.head.dropout=0.25")
    task = instantiate(cfg.task)
    linears = [m for m in task.head.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(task.unet.out_channels, 8), (8, 16)]
    assert any(isinstance(m, torch.nn.Dropout) and m.p == 0.25 for m in task.head.modules())
    plain = instantiate(test_cfg("task=segmentation").task)
    assert list(instantiate(test_cfg("task=segmentation").task, head=None).head.state_dict()) == list(
        plain.head.state_dict())
    assert isinstance(plain.head, PointSegHead)
    with pytest.raises(InstantiationException) as err:
        instantiate(cfg.task, head=torch.nn.Linear(2, 2))
    assert "task.head: expected a heads.segmentation.PointSegHead" in str(err.value.__cause__)
