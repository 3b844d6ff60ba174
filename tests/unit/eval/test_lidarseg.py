"""Devkit-layout lidarseg results writer and the LidarSegEval runner on an exported synthetic set."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("nuscenes")

from unipad.data.nuscenes.categories import FINE_INDEX_TO_LIDARSEG16
from unipad.data.synthetic.export_nuscenes import export_nuscenes
from unipad.data.synthetic.world import SyntheticWorld
from unipad.eval.lidarseg import (
    LidarsegResultsWriter,
    eval_samples,
    eval_set_for,
    lidar_token_of,
    load_nuscenes,
    main,
    missing_split_scenes,
    prediction_path,
    run_lidarseg_eval,
)

VERSION = "v1.0-mini"


@pytest.fixture(scope="module")
def nusc(tmp_path_factory):
    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128)
    # LidarSegEval needs every scene of mini_val (scene-0103 and scene-0916)
    root = export_nuscenes(tmp_path_factory.mktemp("seg") / "root", world, seed=0, train_scenes=0, val_scenes=2,
                           frames_per_scene=1, version=VERSION)
    return load_nuscenes(root, VERSION)


def _gt16(nusc, sd_token: str) -> np.ndarray:
    fine = np.fromfile(f"{nusc.dataroot}/{nusc.get('lidarseg', sd_token)['filename']}", dtype=np.uint8)
    return np.asarray(FINE_INDEX_TO_LIDARSEG16)[fine]


def _write(nusc, results, fn) -> LidarsegResultsWriter:
    writer = LidarsegResultsWriter(results, "mini_val")
    for sample in eval_samples(nusc, "mini_val"):
        sd = lidar_token_of(nusc, sample)
        writer.write(sd, fn(_gt16(nusc, sd)))
    writer.write_submission()
    return writer


def test_ground_truth_predictions_score_one(nusc, tmp_path):
    assert len(eval_samples(nusc, "mini_val")) == 2
    # ignore points (label 0) may carry any prediction in 1..16
    writer = _write(nusc, tmp_path, lambda gt: np.where(gt == 0, 4, gt))
    assert len(writer.written) == 2
    res = run_lidarseg_eval(tmp_path, "mini_val", nusc=nusc)
    assert res["miou"] == pytest.approx(1.0) and res["fwiou"] == pytest.approx(1.0)
    present = [k for k, v in res["iou"].items() if not np.isnan(v)]
    assert len(present) >= 8 and all(res["iou"][k] == pytest.approx(1.0) for k in present)
    meta = json.loads((tmp_path / "mini_val" / "submission.json").read_text())["meta"]
    assert meta["use_lidar"] is True and meta["use_camera"] is False
    from nuscenes.eval.lidarseg.validate_submission import validate_submission

    validate_submission(nusc, str(tmp_path), "mini_val", verbose=False)


def test_known_wrong_predictions(nusc, tmp_path):
    # every point "car": IoU(car) = car points / labelled points, every other present class 0
    _write(nusc, tmp_path, lambda gt: np.full_like(gt, 4))
    res = run_lidarseg_eval(tmp_path, "mini_val", nusc=nusc)
    gts = np.concatenate([_gt16(nusc, lidar_token_of(nusc, s)) for s in eval_samples(nusc, "mini_val")])
    labelled = gts[gts > 0]
    present = np.unique(labelled)
    assert res["iou"]["car"] == pytest.approx((labelled == 4).sum() / labelled.size, rel=1e-5)
    assert res["miou"] == pytest.approx(res["iou"]["car"] / len(present), rel=1e-5)


def test_checks_lengths_and_missing_files(nusc, tmp_path):
    samples = eval_samples(nusc, "mini_val")
    sd0, sd1 = (lidar_token_of(nusc, s) for s in samples)
    writer = LidarsegResultsWriter(tmp_path, "mini_val")
    writer.write(sd0, np.ones(_gt16(nusc, sd0).size, dtype=np.int64))
    with pytest.raises(ValueError, match="missing prediction"):
        run_lidarseg_eval(tmp_path, "mini_val", nusc=nusc)
    writer.write(sd1, np.ones(_gt16(nusc, sd1).size - 1, dtype=np.int64))
    with pytest.raises(ValueError, match="predictions but the cloud has"):
        run_lidarseg_eval(tmp_path, "mini_val", nusc=nusc)
    assert main(["--results", str(tmp_path), "--dataroot", nusc.dataroot, "--version", VERSION]) == 2
    writer.write(sd1, np.ones(_gt16(nusc, sd1).size, dtype=np.int64))
    assert main(["--results", str(tmp_path), "--dataroot", nusc.dataroot, "--version", VERSION]) == 0


def test_writer_validates_and_writes_uint8(tmp_path):
    writer = LidarsegResultsWriter(tmp_path, "val")
    path = writer.write("abc", np.array([1, 16, 3]))
    assert path == prediction_path(tmp_path, "val", "abc") and path.name == "abc_lidarseg.bin"
    assert np.fromfile(path, dtype=np.uint8).tolist() == [1, 16, 3]
    for bad, match in [(np.array([0, 1]), "1..16"), (np.array([17]), "1..16"), (np.array([1.0]), "integer"),
                       (np.zeros((2, 2), dtype=int), "integer")]:
        with pytest.raises(ValueError, match=match):
            writer.write("abc", bad)
    with pytest.raises(ValueError, match="meta"):
        LidarsegResultsWriter(tmp_path, "val", meta={"use_lidar": True})


def test_eval_set_names():
    assert eval_set_for("v1.0-mini") == "mini_val" and eval_set_for("v1.0-mini", "train") == "mini_train"
    assert eval_set_for("v1.0-trainval") == "val" and eval_set_for("v1.0-test", "test") == "test"
    with pytest.raises(ValueError, match="version"):
        eval_set_for("v2.0")
    with pytest.raises(ValueError, match="split"):
        eval_set_for("v1.0-mini", "dev")


def test_incomplete_or_custom_splits_are_refused(nusc, tmp_path):
    assert missing_split_scenes(nusc, "mini_val") == []
    assert len(missing_split_scenes(nusc, "mini_train")) == 8  # the fixture exported no train scene
    LidarsegResultsWriter(tmp_path, "mini_train")
    with pytest.raises(ValueError, match="lacks 8 of its scenes"):
        run_lidarseg_eval(tmp_path, "mini_train", nusc=nusc)
    with pytest.raises(ValueError, match="not a predefined devkit split"):
        missing_split_scenes(nusc, "my_val")


def test_custom_split_scores_exactly_as_the_devkit_split_of_the_same_scenes(nusc, tmp_path):
    """The export's custom split synthetic_val (splits.json) holds the mini_val scenes here: the same imperfect
    predictions scored through either name give the devkit's same numbers."""
    assert eval_samples(nusc, "synthetic_val") == eval_samples(nusc, "mini_val")
    assert missing_split_scenes(nusc, "synthetic_val") == []
    rng = np.random.default_rng(0)
    preds = {}
    for split in ("mini_val", "synthetic_val"):
        writer = LidarsegResultsWriter(tmp_path, split)
        for sample in eval_samples(nusc, split):
            sd = lidar_token_of(nusc, sample)
            gt = _gt16(nusc, sd)
            if sd not in preds:  # every third point wrong
                wrong = rng.integers(1, 17, gt.size)
                preds[sd] = np.where((np.arange(gt.size) % 3 == 0) | (gt == 0), wrong, gt)
            writer.write(sd, preds[sd])
    ours, theirs = (run_lidarseg_eval(tmp_path, s, nusc=nusc) for s in ("synthetic_val", "mini_val"))
    assert 0.2 < theirs["miou"] < 0.95
    assert ours["miou"] == theirs["miou"] and ours["fwiou"] == theirs["fwiou"]
    assert json.dumps(ours["iou"]) == json.dumps(theirs["iou"])


def test_trainval_export_with_few_val_scenes_is_scored_by_its_custom_split(tmp_path):
    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128)
    root = export_nuscenes(tmp_path / "root", world, seed=0, train_scenes=1, val_scenes=3, frames_per_scene=2,
                           version="v1.0-trainval")
    splits = json.loads((root / "v1.0-trainval" / "splits.json").read_text())
    from nuscenes.utils import splits as devkit_splits

    assert splits == {"synthetic_train": devkit_splits.train[:1], "synthetic_val": devkit_splits.val[:3]}
    tv = load_nuscenes(root, "v1.0-trainval")
    assert len(missing_split_scenes(tv, "val")) == 147  # the predefined split needs all 150 scenes
    assert len(eval_samples(tv, "synthetic_val")) == 6
    writer = LidarsegResultsWriter(tmp_path / "res", "synthetic_val")
    for sample in eval_samples(tv, "synthetic_val"):
        sd = lidar_token_of(tv, sample)
        writer.write(sd, np.where(_gt16(tv, sd) == 0, 4, _gt16(tv, sd)))
    assert run_lidarseg_eval(tmp_path / "res", "synthetic_val", nusc=tv)["miou"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="lacks 147 of its scenes"):
        run_lidarseg_eval(tmp_path / "res", "val", nusc=tv)
