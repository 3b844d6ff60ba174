"""Detection task: the stage hand-off per selectable part, masks, exports (composed from the real config)."""
from __future__ import annotations

import pytest
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate

from tests.conftest import compose_config
from unipad.artifacts.export import export_pretrained, read_pretrained
from unipad.data.collate import collate_frames

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: small ops run faster on one thread

BAD = (ValueError, InstantiationException)  # Hydra wraps the ValueError of a constructor


def _cfg(tmp_path, modality: str, *extra: str):
    over = ["task=detection", f"modality={modality}", "preset=test", *extra]
    if modality != "lidar":
        over.append("encoder=convnext_pico")
    return compose_config(over, run_dir=tmp_path / "run")


def _export(cfg, tmp_path, modality: str):
    """A pre-training export of every hand-off part, with weights unlike any fresh init (every parameter
    shifted). The parts come from a fresh task of the same config, so they follow the branch's own parts."""
    parts = {k: v for k, v in instantiate(cfg.task).handoff_modules().items()}
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for m in parts.values():
            for p in m.parameters():
                p.add_(torch.randn(p.shape, generator=g))
    return export_pretrained(tmp_path / "pretrained.pt", parts, config={}), parts


def _same(module, state: dict) -> bool:
    own = module.state_dict()
    return set(own) == set(state) and all(torch.equal(own[k], state[k]) for k in own)


def _params_differ(module, state: dict) -> bool:
    return any(not torch.equal(p.detach(), state[n]) for n, p in module.named_parameters())


@pytest.mark.parametrize("parts", [["encoder"], ["encoder", "fpn"], ["encoder", "fpn", "view_transform"]],
                         ids=["encoder", "encoder+fpn", "encoder+fpn+view_transform"])
def test_camera_handoff_loads_exactly_the_selected_parts(parts, tmp_path):
    cfg = _cfg(tmp_path, "camera")
    path, _ = _export(cfg, tmp_path, "camera")
    saved = read_pretrained(path)["parts"]
    task = instantiate(cfg.task, pretrained=str(path), pretrained_parts=parts)
    loaded = {"encoder": "camera_encoder"}
    want = [loaded.get(p, p) for p in parts]
    assert task.loaded_parts == want
    modules = task.handoff_modules()
    for name in ("camera_encoder", "fpn", "view_transform", "projection"):
        assert sum(1 for _ in modules[name].parameters()) > 0, name  # every part has weights to compare
        if name in want:
            assert _same(modules[name], saved[name]), name
        else:
            assert _params_differ(modules[name], saved[name]), name  # fresh, not loaded


def test_lidar_handoff_own_vs_shared_projection(tmp_path):
    cfg = _cfg(tmp_path, "lidar")
    path, _ = _export(cfg, tmp_path, "lidar")
    saved = read_pretrained(path)["parts"]
    own = instantiate(cfg.task, pretrained=str(path))  # default: every part but the projection
    assert own.loaded_parts == ["lidar_encoder", "lidar_dense_encoder"]
    assert _same(own.branches["lidar"].encoder, saved["lidar_encoder"])
    assert _same(own.branches["lidar"].dense, saved["lidar_dense_encoder"])
    assert _params_differ(own.projection, saved["projection"])
    shared = instantiate(cfg.task, pretrained=str(path), pretrained_parts=["encoder"], share_projection=True)
    assert shared.loaded_parts == ["lidar_encoder", "lidar_dense_encoder", "projection"]
    assert _same(shared.projection, saved["projection"])
    scratch = instantiate(cfg.task, pretrained=None)
    assert scratch.loaded_parts == [] and _params_differ(scratch.branches["lidar"].encoder, saved["lidar_encoder"])
    with pytest.raises(BAD, match="unknown part 'fpn'"):
        instantiate(cfg.task, pretrained=str(path), pretrained_parts=["encoder", "fpn"])


def test_fusion_encoder_shorthand_loads_both_encoders(tmp_path):
    cfg = _cfg(tmp_path, "fusion")
    path, _ = _export(cfg, tmp_path, "fusion")
    saved = read_pretrained(path)["parts"]
    task = instantiate(cfg.task, pretrained=str(path), pretrained_parts=["encoder"])
    assert sorted(task.loaded_parts) == ["camera_encoder", "lidar_dense_encoder", "lidar_encoder"]
    m = task.handoff_modules()
    assert _same(m["lidar_encoder"], saved["lidar_encoder"]) and _same(m["camera_encoder"], saved["camera_encoder"])
    assert _params_differ(m["fpn"], saved["fpn"])


def test_missing_part_and_strictness(tmp_path):
    cfg = _cfg(tmp_path, "camera")
    partial = export_pretrained(tmp_path / "enc_only.pt", {"camera_encoder": instantiate(cfg.encoder)}, config={})
    with pytest.raises(BAD, match="has no part 'fpn'"):
        instantiate(cfg.task, pretrained=str(partial), pretrained_parts=["encoder", "fpn"])
    wrong = export_pretrained(tmp_path / "wrong.pt", {"camera_encoder": torch.nn.Linear(2, 2)}, config={})
    with pytest.raises(BAD, match="missing"):
        instantiate(cfg.task, pretrained=str(wrong), pretrained_parts=["encoder"])
    lax = instantiate(cfg.task, pretrained=str(wrong), pretrained_parts=["encoder"], pretrained_strict=False)
    assert lax.handoff_report.missing["camera_encoder"]


def test_task_refuses_masked_branches_and_exports_its_parts(tmp_path):
    cfg = _cfg(tmp_path, "lidar", "branches.lidar.mask=${mask}")
    with pytest.raises(BAD, match="branches.lidar.mask"):
        instantiate(cfg.task)
    cfg = _cfg(tmp_path, "lidar")
    task = instantiate(cfg.task)
    assert set(task.export_modules()) == {"lidar_encoder", "lidar_dense_encoder", "projection", "head"}
    with pytest.raises(BAD, match="unknown term"):  # the head's own terms are weighted by the head
        instantiate(cfg.task, loss_weights={"depth_net": 1.0, "heatmap": 1.0})


@pytest.mark.parametrize("modality", ["lidar", "camera", "fusion"])
def test_both_heads_take_the_same_volume_and_load_the_same_parts(tmp_path, modality):
    """head=center and head=uvtr: the same hand-off parts, loaded strictly from one export; a training step."""
    cfgs = {h: _cfg(tmp_path / h, modality, f"head={h}") for h in ("center", "uvtr")}
    export, parts = _export(cfgs["center"], tmp_path, modality)
    tasks = {h: instantiate(c.task, pretrained=str(export)) for h, c in cfgs.items()}
    assert set(tasks["center"].handoff_modules()) == set(tasks["uvtr"].handoff_modules())
    for h, task in tasks.items():
        assert sorted(task.loaded_parts) == sorted(k for k in parts if k != "projection"), h
        for name in task.loaded_parts:
            assert _same(task.handoff_modules()[name], parts[name].state_dict()), (h, name)
    from unipad.heads.center_head import CenterHead
    from unipad.heads.uvtr_head import UVTRHead

    assert isinstance(tasks["center"].head, CenterHead) and isinstance(tasks["uvtr"].head, UVTRHead)
    dm = instantiate(cfgs["center"].data)
    dm.setup("fit")
    batch = collate_frames([dm.train_set[0]])
    assert len(batch.boxes[0]) > 0
    for h, task in tasks.items():
        task.train()
        total, terms, *_ = task.shared_step(batch)
        assert torch.isfinite(total) and terms, h
        expect = {"heatmap", "bbox"} if h == "center" else {"cls", "bbox", "iou", "dn_cls", "dn_bbox", "dn_iou"}
        assert expect <= set(terms), (h, sorted(terms))


def test_training_boxes_drop_boxes_without_points(tmp_path):
    cfg = _cfg(tmp_path, "lidar")
    task = instantiate(cfg.task)
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0, 0, 0], [5.0, 0, 0, 4, 2, 1.5, 0, 0, 0]])
    batch = collate_frames([{"points": torch.randn(10, 4), "boxes": boxes, "box_labels": torch.tensor([0, 1]),
                             "num_lidar_pts": torch.tensor([3, 0])}])
    kept, labels = task.training_boxes(batch)
    assert kept[0].tolist() == boxes[:1].tolist() and labels[0].tolist() == [0]
    out, _ = task(batch)
    losses = task.head.loss(out, kept, labels)
    assert all(torch.isfinite(v) for v in losses.values())


@pytest.mark.parametrize("modality,extra", [("lidar", ()), ("fusion", ("fuser=concat",)), ("lidar", ("head=uvtr",))])
def test_the_finetuned_export_holds_every_model_weight(tmp_path, modality, extra):
    """eval.py / predict.py rebuild a fine-tune from finetuned.pt alone: no weight may be left out."""
    from unipad.app.evaluate import uncovered_keys

    task = instantiate(_cfg(tmp_path, modality, *extra).task)
    assert uncovered_keys(task, task.export_modules()) == []


def test_the_evaluator_and_pictures_are_handed_in_and_hold_no_weights(tmp_path):
    """Scoring and drawing are objects the config hands to the task (task.evaluator, task.pictures); neither adds a
    state-dict key, so checkpoints of earlier runs keep loading."""
    from unipad.callbacks.pictures import DetectionPicture

    from unipad.eval.detection_evaluator import DetectionEvaluator

    cfg = _cfg(tmp_path, "lidar", "task.evaluator.quick_metric_score=0.4", "task.pictures.bev.every_n_epochs=3",
               "task.evaluator.attribute_rule=default")
    default = instantiate(cfg.task)
    ev = default.evaluator
    assert isinstance(ev, DetectionEvaluator) and (ev.quick_metric_score, ev.attribute_rule) == (0.4, "default")
    (pic,) = default.configure_callbacks()
    assert isinstance(pic, DetectionPicture) and (pic.every_n_epochs, pic.score_threshold) == (3, 0.4)
    mine, pics = DetectionEvaluator(quick_metric_score=0.1), [DetectionPicture(every_n_epochs=0)]
    handed = instantiate(cfg.task, evaluator=mine, pictures={"bev": pics[0]})
    assert handed.evaluator is mine and handed.configure_callbacks() == pics
    handed.set_pictures({"bev": pics[0], "dropped": None})  # the config's mapping form; null drops an entry
    assert handed.configure_callbacks() == pics
    assert set(handed.state_dict()) == set(default.state_dict())
    assert not any(k.startswith(("evaluator", "pictures")) for k in default.state_dict())
    with pytest.raises(BAD, match="attribute_rule='fast'"):
        instantiate(_cfg(tmp_path, "lidar", "task.evaluator.attribute_rule=fast").task)
