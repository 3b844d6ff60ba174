"""benchmarks/scene_scores.py (gain_v2.py, camera.py): the devkit's evaluators on each scene's samples, known
answers on a two-scene export (one scene predicted perfectly, the other not at all / wrongly)."""
import sys

import numpy as np
import pytest

from tests.conftest import ROOT

pytest.importorskip("nuscenes")

from unipad.data.nuscenes.categories import FINE_INDEX_TO_LIDARSEG16
from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET
from unipad.data.synthetic.export_nuscenes import export_nuscenes
from unipad.data.synthetic.world import SyntheticWorld
from unipad.eval.lidarseg import LidarsegResultsWriter, lidar_token_of, load_nuscenes
from unipad.eval.nuscenes_detection import NuScenesDetectionEvaluator

sys.path.insert(0, str(ROOT / "benchmarks"))
import scene_scores

SPLIT = "mini_val"  # scene-0103, scene-0916: the export's val scenes 10000 and 10001


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128)
    root = export_nuscenes(tmp_path_factory.mktemp("scenes") / "root", world, seed=0, train_scenes=0, val_scenes=2,
                           frames_per_scene=1)
    return load_nuscenes(root, "v1.0-mini"), world


def test_per_scene_detection_scores_each_scene_alone(exported, tmp_path):
    from pyquaternion import Quaternion

    nusc, world = exported
    ev = NuScenesDetectionEvaluator(nusc.dataroot, "v1.0-mini", SPLIT)

    def rigid(rec):
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = Quaternion(rec["rotation"]).rotation_matrix, rec["translation"]
        return t

    results = {}
    for i, scene in enumerate(("scene-0103", "scene-0916")):
        for k, token in enumerate(scene_scores.scene_samples(nusc, scene)):
            sd = nusc.get("sample_data", nusc.get("sample", token)["data"]["LIDAR_TOP"])
            l2g = rigid(nusc.get("ego_pose", sd["ego_pose_token"])) @ rigid(nusc.get("calibrated_sensor",
                                                                                      sd["calibrated_sensor_token"]))
            f = world.frame(0, VAL_SCENE_OFFSET + i, k, cameras=False)
            keep = (f["num_lidar_pts"] > 0) & (i == 0)  # scene 1: no detection at all
            boxes = f["boxes"][keep].astype(np.float64)
            results[token] = ev.results(token, boxes, np.ones(len(boxes)), f["box_labels"][keep], l2g)
    ev.write(tmp_path / "results.json", results)
    scores = scene_scores.per_scene_detection(nusc, SPLIT, tmp_path / "results.json", "detection_cvpr_2019", tmp_path / "o")
    assert sorted(scores) == ["scene-0103", "scene-0916"]
    good, bad = scores["scene-0103"], scores["scene-0916"]
    present = [k for k, v in good.items() if k.startswith("AP_") and v > 0]
    assert present and all(good[k] == pytest.approx(1.0) for k in present)  # perfect where the scene has the class
    assert good["mAP"] == pytest.approx(len(present) / 10)
    assert bad["mAP"] == 0.0 and bad["NDS"] == 0.0 and good["NDS"] > 0.4


def test_per_scene_segmentation_scores_each_scene_alone(exported, tmp_path):
    nusc, _ = exported
    writer = LidarsegResultsWriter(tmp_path, SPLIT)
    for scene in ("scene-0103", "scene-0916"):
        for token in scene_scores.scene_samples(nusc, scene):
            sd = lidar_token_of(nusc, token)
            fine = np.fromfile(f"{nusc.dataroot}/{nusc.get('lidarseg', sd)['filename']}", dtype=np.uint8)
            gt = np.asarray(FINE_INDEX_TO_LIDARSEG16)[fine]
            # scene-0103 perfect (ignore points: any class), scene-0916 all "car"
            writer.write(sd, np.where(gt == 0, 4, gt) if scene == "scene-0103" else np.full_like(gt, 4))
    writer.write_submission()
    scores = scene_scores.per_scene_segmentation(nusc, SPLIT, tmp_path)
    assert scores["scene-0103"]["miou"] == pytest.approx(1.0)
    assert 0 < scores["scene-0916"]["miou"] < 0.5


def test_gt_range_counts_the_scored_boxes_within_the_grid(exported, tmp_path, monkeypatch):
    import gt_range
    import yaml

    nusc, _ = exported
    monkeypatch.setattr(scene_scores, "test_data_root", lambda cfg: nusc.dataroot)
    counts = {}
    for half in (200.0, 0.5):
        cfg = {"data": {"val_split": SPLIT, "version": "v1.0-mini", "splits": {}}, "grid": {"pc_range": [
            -half, -half, -3, half, half, 3]}, "task": {"evaluator": {"eval_config": "detection_cvpr_2019"}}}
        (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
        counts[half] = gt_range.gt_range(tmp_path)
    wide, narrow = counts[200.0], counts[0.5]
    assert wide["scored"] > 0 and wide["within_grid"] == wide["scored"] and narrow["within_grid"] == 0
    assert wide["scored"] == narrow["scored"] == sum(c["scored"] for c in wide["classes"].values())
    assert wide["classes"]["car"]["class_range_m"] == 50 and wide["grid_radius_m"] == 200.0
