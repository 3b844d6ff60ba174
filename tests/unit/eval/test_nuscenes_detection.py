"""nuScenes detection results writer (LiDAR -> global) and devkit runner, on an exported synthetic set."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from unipad.eval.nuscenes_detection import (
    NuScenesDetectionEvaluator,
    box_attributes,
    boxes_to_global,
    matrix_to_quaternion,
    sample_results,
    write_results,
)
from unipad.plotting.detection import bev_plot


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


def test_boxes_to_global_known_answer():
    T = np.eye(4)
    T[:3, :3] = _rz(math.pi / 2)
    T[:3, 3] = [100.0, 50.0, 2.0]
    box = np.array([[1.0, 2.0, -1.0, 4.0, 2.0, 1.5, 0.25, 3.0, 0.0]])
    g = boxes_to_global(box, T)
    assert np.allclose(g.translation, [[100 - 2.0, 50 + 1.0, 1.0]])  # x_l -> +y_g, y_l -> -x_g
    assert np.allclose(g.size, [[2.0, 4.0, 1.5]])  # devkit order w, l, h
    assert np.allclose(g.velocity, [[0.0, 3.0]])
    yaw = 2 * math.atan2(g.rotation[0, 3], g.rotation[0, 0])  # pure z rotation: q = (cos a/2, 0, 0, sin a/2)
    assert yaw == pytest.approx(math.pi / 2 + 0.25)
    assert np.allclose(g.rotation[0, 1:3], 0)


def test_matrix_to_quaternion_matches_pyquaternion():
    pyq = pytest.importorskip("pyquaternion")
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    R = np.stack([pyq.Quaternion(v).rotation_matrix for v in q])
    assert np.abs(matrix_to_quaternion(R) - q).max() < 1e-12
    half_turn = matrix_to_quaternion(_rz(math.pi)[None])[0]  # w = 0 exactly: the hard case
    assert np.allclose(np.abs(half_turn), [0, 0, 0, 1])


def test_attributes_by_rule():
    labels = np.array([0, 0, 5, 7, 8])  # car, car, pedestrian, bicycle, traffic_cone
    vel = np.array([[5.0, 0], [0, 0.1], [1.0, 0], [0, 0], [3, 0]])
    assert box_attributes(labels, vel) == ["vehicle.moving", "vehicle.parked", "pedestrian.moving",
                                           "cycle.without_rider", ""]
    assert box_attributes(labels, vel, "default")[:2] == ["vehicle.parked", "vehicle.parked"]
    with pytest.raises(ValueError, match="attribute_rule"):
        box_attributes(labels, vel, "oracle")


def test_write_results_covers_exactly_the_split(tmp_path):
    rows = sample_results("a", np.zeros((600, 9)) + [0, 0, 0, 1, 1, 1, 0, 0, 0], np.linspace(0, 1, 600),
                          np.zeros(600, dtype=int), np.eye(4))
    assert len(rows) == 500 and rows[0]["detection_score"] == 1.0  # the devkit's cap, best scores kept
    report = write_results(tmp_path / "r.json", {"a": rows}, ["a", "b"], {"use_lidar": True})
    assert report == {"samples": 2, "boxes": 500, "missing": 1}
    data = json.loads((tmp_path / "r.json").read_text())
    assert set(data["results"]) == {"a", "b"} and data["results"]["b"] == []
    assert data["meta"]["use_lidar"] is True and data["meta"]["use_camera"] is False
    with pytest.raises(ValueError, match="not in the evaluated split"):
        write_results(tmp_path / "r.json", {"c": []}, ["a"])
    with pytest.raises(ValueError, match="labels outside"):
        sample_results("a", np.zeros((1, 9)), np.ones(1), np.array([10]), np.eye(4))


def test_bev_plot_writes_png(tmp_path):
    box = np.array([[1.0, 2.0, -1.0, 4.0, 2.0, 1.5, 0.25, 0.0, 0.0]])
    img = bev_plot(tmp_path / "p.png", np.random.default_rng(0).normal(size=(100, 3)) * 5, box, np.array([0]), box,
                   np.array([0.9]), np.array([0]), (-10, -10, 10, 10))
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_bev_plot_has_a_legend_and_whole_class_names(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    figs = []
    monkeypatch.setattr(plt, "close", figs.append)
    box = np.array([[1.0, 2.0, -1.0, 4.0, 2.0, 1.5, 0.25, 0.0, 0.0]])
    bev_plot(tmp_path / "p.png", None, box, np.array([5]), box, np.array([0.9]), np.array([5]), (-10, -10, 10, 10),
             score_threshold=0.4)
    (ax,) = figs[0].axes
    assert [t.get_text() for t in ax.texts] == ["pedestrian"]  # label 5, not cut to 4 letters
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[0].startswith("ground truth") and "score >= 0.4" in legend[1]


# ----------------------------------------------------------------------------- devkit on an exported set


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pytest.importorskip("nuscenes")
    from unipad.data.synthetic.export_nuscenes import export_nuscenes
    from unipad.data.synthetic.world import SyntheticWorld

    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=512)
    root = export_nuscenes(tmp_path_factory.mktemp("det") / "ns", world, seed=0, train_scenes=0, val_scenes=1,
                           frames_per_scene=3)
    return root, world


def _world_frames(evaluator: NuScenesDetectionEvaluator, world):
    """(sample token, lidar2global from the devkit tables, world frame) of every exported val sample.

    The boxes come from the synthetic world itself (not from a reader), and the LiDAR pose from
    the devkit's calibrated_sensor and ego_pose records, so the writer is checked independently.
    """
    from pyquaternion import Quaternion

    from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET

    nusc = evaluator.nusc

    def rigid(rec):
        T = np.eye(4)
        T[:3, :3] = Quaternion(rec["rotation"]).rotation_matrix
        T[:3, 3] = rec["translation"]
        return T

    scene = nusc.scene[0]
    token, k = scene["first_sample_token"], 0
    while token:
        sample = nusc.get("sample", token)
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        l2g = rigid(nusc.get("ego_pose", sd["ego_pose_token"])) @ rigid(nusc.get("calibrated_sensor",
                                                                                  sd["calibrated_sensor_token"]))
        yield token, l2g, world.frame(0, VAL_SCENE_OFFSET, k, cameras=False)
        token, k = sample["next"], k + 1


def _score(evaluator, world, tmp_path, name, shift=0.0, zero_velocity=False):
    results = {}
    for token, l2g, f in _world_frames(evaluator, world):
        keep = f["num_lidar_pts"] > 0  # the devkit drops boxes without points from the ground truth
        b = f["boxes"][keep].astype(np.float64)
        b[:, 0] += shift
        if zero_velocity:
            b[:, 7:9] = 0
        results[token] = evaluator.results(token, b, np.ones(len(b)), f["box_labels"][keep], l2g)
    evaluator.write(tmp_path / f"{name}.json", results)
    return evaluator.evaluate(tmp_path / f"{name}.json", tmp_path / name)


def test_ground_truth_as_predictions_scores_nds_one(exported, tmp_path):
    root, world = exported
    ev = NuScenesDetectionEvaluator(root, "v1.0-mini", "mini_val")
    assert len(ev.sample_tokens) == 3
    m = _score(ev, world, tmp_path, "gt")
    aps = {k: v for k, v in m.items() if k.startswith("AP/")}
    assert len(aps) == 10 and all(v == pytest.approx(1.0, abs=1e-9) for v in aps.values()), aps  # all 10 classes
    assert m["mAP"] == pytest.approx(1.0, abs=1e-9)
    assert m["NDS"] == pytest.approx(1.0, abs=1e-5)  # velocities: analytic vs the devkit's finite difference
    for k in ("mATE", "mASE", "mAOE", "mAAE"):
        assert m[k] == pytest.approx(0.0, abs=1e-5), k
    assert (tmp_path / "gt" / "metrics_summary.json").is_file()


def test_devkit_calibration_points(exported, tmp_path):
    """Known answers that a frame or unit error in the writer would break."""
    root, world = exported
    ev = NuScenesDetectionEvaluator(root, "v1.0-mini", "mini_val")
    shifted = _score(ev, world, tmp_path, "shift", shift=0.7)  # misses only the 0.5 m threshold
    assert shifted["mAP"] == pytest.approx(0.75, abs=1e-9)
    assert shifted["mATE"] == pytest.approx(0.7, abs=1e-4)
    still = _score(ev, world, tmp_path, "still", zero_velocity=True)
    assert still["mAP"] == pytest.approx(1.0, abs=1e-9) and still["mAVE"] > 0.3 and still["NDS"] < 0.97
    ev.write(tmp_path / "empty.json", {})
    with pytest.raises(ValueError, match="no detections"):
        ev.evaluate(tmp_path / "empty.json", tmp_path / "empty")


def test_a_failed_devkit_evaluation_leaves_nothing_behind(tmp_path):
    """score_results: the devkit's AssertionError becomes one ValueError; the results file and eval folder go."""
    from unipad.eval.nuscenes_detection import score_results

    class Evaluator:
        def __init__(self, boxes, fail):
            self.boxes, self.fail = boxes, fail

        def write(self, path, results):
            path.write_text("{}")
            return {"boxes": self.boxes}

        def evaluate(self, path, output_dir):
            output_dir.mkdir()
            (output_dir / "metrics_summary.json").write_text("{}")
            if self.fail:
                raise AssertionError("Error: Box size must be positive!")
            return {"NDS": 0.5}

    path, out = tmp_path / "results.json", tmp_path / "eval"
    with pytest.raises(ValueError, match=r"results\.json: the devkit's DetectionEval failed \(AssertionError: Error: "
                                         r"Box size must be positive!\); results file removed$"):
        score_results(Evaluator(3, True), path, {}, out)
    assert not path.exists() and not out.exists()
    assert score_results(Evaluator(3, False), path, {}, out) == ({"boxes": 3}, {"NDS": 0.5}) and path.exists()
    assert score_results(Evaluator(0, False), tmp_path / "none.json", {}, tmp_path / "e2") == ({"boxes": 0}, None)


def test_grid_class_range_and_the_clipped_config():
    from unipad.eval.nuscenes_detection import detection_config, grid_class_range

    assert grid_class_range([-32, -32, -3, 32, 32, 3]) == 32.0
    assert grid_class_range([-54, -50, -5, 60, 54, 3]) == 50.0  # the nearest side
    with pytest.raises(ValueError, match="LiDAR origin"):
        grid_class_range([1, -5, -3, 10, 5, 3])
    pytest.importorskip("nuscenes")
    official = detection_config("detection_cvpr_2019")
    clipped = detection_config("detection_cvpr_2019", 32.0)
    assert official.class_range["car"] == 50 and official.class_range["barrier"] == 30
    assert clipped.class_range == {k: min(v, 32.0) for k, v in official.class_range.items()}
    assert clipped.dist_ths == official.dist_ths and clipped.min_recall == official.min_recall


def test_clipped_class_ranges_do_not_count_ground_truth_beyond_them(exported, tmp_path):
    """Predicting exactly the ground truth within R of the ego: every class present there scores AP 1 with the
    ranges clipped to R, and less where the official ranges also count the boxes beyond R."""
    root, world = exported
    ev = NuScenesDetectionEvaluator(root, "v1.0-mini", "mini_val")
    nusc = ev.nusc
    frames = []  # (token, lidar2global, boxes, labels, ego distance of each box)
    for token, l2g, f in _world_frames(ev, world):
        sd = nusc.get("sample_data", nusc.get("sample", token)["data"]["LIDAR_TOP"])
        ego_xy = np.asarray(nusc.get("ego_pose", sd["ego_pose_token"])["translation"][:2])
        b = f["boxes"][f["num_lidar_pts"] > 0].astype(np.float64)
        centres = (l2g[:3, :3] @ b[:, :3].T).T + l2g[:3, 3]
        frames.append((token, l2g, b, f["box_labels"][f["num_lidar_pts"] > 0],
                       np.linalg.norm(centres[:, :2] - ego_xy, axis=1)))
    # R: the middle of the widest gap between box distances in 8-24 m (no box near the edge)
    dist = np.sort(np.concatenate([[8.0, 24.0], *(d[(d > 8) & (d < 24)] for *_, d in frames)]))
    k = int(np.argmax(np.diff(dist)))
    radius = float(dist[k] + dist[k + 1]) / 2
    results, near_classes = {}, set()
    for token, l2g, b, labels, d in frames:
        near = d < radius
        near_classes |= {int(c) for c in labels[near]}
        results[token] = ev.results(token, b[near], np.ones(int(near.sum())), labels[near], l2g)
    ev.write(tmp_path / "near.json", results)
    full = ev.evaluate(tmp_path / "near.json", tmp_path / "full")
    clipped = NuScenesDetectionEvaluator(root, "v1.0-mini", "mini_val", max_range=radius).evaluate(
        tmp_path / "near.json", tmp_path / "clipped")
    from unipad.data.classes import DETECTION_CLASSES

    present = [DETECTION_CLASSES[c] for c in sorted(near_classes)]
    assert present and all(clipped[f"AP/{c}"] == pytest.approx(1.0, abs=1e-9) for c in present)
    assert any(full[f"AP/{c}"] < 1.0 - 1e-6 for c in present)  # the official ranges count the far boxes too
