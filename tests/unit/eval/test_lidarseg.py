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
