"""Synthetic -> nuScenes exporter: the devkit loads the export and gives back our frames."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes")

from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.common.loaders import load_gt  # noqa: E402
from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES as DEVKIT_ATTRIBUTE_NAMES  # noqa: E402
from nuscenes.eval.detection.data_classes import DetectionBox  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402
from nuscenes.eval.detection.utils import category_to_detection_name  # noqa: E402
from nuscenes.eval.lidarseg.utils import LidarsegClassMapper  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.utils import splits  # noqa: E402
from nuscenes.utils.color_map import get_colormap  # noqa: E402
from nuscenes.utils.data_classes import Box, LidarPointCloud  # noqa: E402
from PIL import Image  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

from unipad.data.classes import DETECTION_CLASSES, LIDARSEG_CLASSES  # noqa: E402
from unipad.data.nuscenes import categories as C  # noqa: E402
from unipad.data.points import RING, TIME_LAG  # noqa: E402
from unipad.data.synthetic import export_nuscenes as E  # noqa: E402
from unipad.data.synthetic.datamodule import VAL_SCENE_OFFSET  # noqa: E402
from unipad.data.synthetic.world import SyntheticWorld  # noqa: E402

VERSION = "v1.0-mini"
# Seed 8: train scene 0 is on a curved road, train scene 1 and the val scene are straight, and the
# val scene's two frames hold boxes with LiDAR points of all 10 detection classes in range.
SEED = 8
FRAMES = 2
SCENES = [(0, "scene-0061"), (1, "scene-0553"), (VAL_SCENE_OFFSET, "scene-0103")]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _transform(translation, rotation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Quaternion(rotation).rotation_matrix
    t[:3, 3] = translation
    return t


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=128)
    root = E.export_nuscenes(tmp_path_factory.mktemp("nusc") / "data", world, seed=SEED, train_scenes=2,
                             val_scenes=1, frames_per_scene=FRAMES, version=VERSION)
    nusc = NuScenes(VERSION, str(root), verbose=False)
    frames = {(s, k): world.frame(SEED, s, k) for s, _ in SCENES for k in range(FRAMES)}
    # sample token of (scene index, frame)
    by_name = {sc["name"]: sc for sc in nusc.scene}
    tokens = {}
    for s, name in SCENES:
        tok = by_name[name]["first_sample_token"]
        for k in range(FRAMES):
            tokens[(s, k)] = tok
            tok = nusc.get("sample", tok)["next"]
        assert tok == ""
    return {"world": world, "root": root, "nusc": nusc, "frames": frames, "tokens": tokens}


def _lidar_calib(nusc: NuScenes, sample_token: str) -> tuple[dict, np.ndarray, np.ndarray]:
    sd = nusc.get("sample_data", nusc.get("sample", sample_token)["data"]["LIDAR_TOP"])
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    return sd, _transform(cs["translation"], cs["rotation"]), _transform(pose["translation"], pose["rotation"])


# ----------------------------------------------------------------------------- tables


def test_tables_load_with_expected_counts(export):
    nusc, frames, root = export["nusc"], export["frames"], Path(export["root"])
    for name in (*E.TABLES, "lidarseg"):
        assert (root / VERSION / f"{name}.json").is_file()
    assert len(nusc.scene) == 3 and len(nusc.log) == 3 and len(nusc.map) == 3
    assert [sc["name"] for sc in nusc.scene] == [n for _, n in SCENES]
    assert len(nusc.sample) == 3 * FRAMES
    assert len(nusc.sample_data) == 7 * 3 * FRAMES and len(nusc.ego_pose) == 7 * 3 * FRAMES
    assert len(nusc.lidarseg) == 3 * FRAMES
    assert len(nusc.sensor) == 7 and len(nusc.calibrated_sensor) == 7 * 3
    assert len(nusc.attribute) == 8 and len(nusc.visibility) == 4
    assert [(c["index"], c["name"]) for c in nusc.category] == list(enumerate(get_colormap()))
    assert len(nusc.sample_annotation) == sum(len(f["boxes"]) for f in frames.values())
    n_inst = sum(len({int(i) for k in range(FRAMES) for i in frames[(s, k)]["box_instance_ids"]}) for s, _ in SCENES)
    assert len(nusc.instance) == n_inst
    for sc in nusc.scene:
        assert sc["nbr_samples"] == FRAMES
        first = nusc.get("sample", sc["first_sample_token"])
        last = nusc.get("sample", sc["last_sample_token"])
        assert first["prev"] == "" and last["next"] == ""
        assert last["timestamp"] - first["timestamp"] == round((FRAMES - 1) * export["world"].dt * 1e6)
    for sample in nusc.sample:  # every keyframe has all seven channels
        assert set(sample["data"]) == {"LIDAR_TOP", *export["world"].camera_names}
    info = json.loads((root / E.EXPORT_INFO).read_text())
    assert info["world_config"] == export["world"].config() and info["seed"] == SEED
    assert [s["scene_index"] for s in info["scenes"]] == [s for s, _ in SCENES]


def test_category_tables_match_the_devkit(export):
    nusc = export["nusc"]
    assert list(get_colormap()) == list(C.CATEGORY_NAMES)
    assert nusc.lidarseg_name2idx_mapping == C.CATEGORY_INDEX
    for name in C.CATEGORY_NAMES:
        assert category_to_detection_name(name) == C.CATEGORY_TO_DETECTION_CLASS.get(name)
    mapper = LidarsegClassMapper(nusc)
    assert mapper.coarse_name_2_coarse_idx_mapping == {("ignore" if i == 0 else n): i
                                                       for i, n in enumerate(LIDARSEG_CLASSES)}
    assert mapper.fine_idx_2_coarse_idx_mapping == dict(enumerate(C.FINE_INDEX_TO_LIDARSEG16))
    assert sorted(DEVKIT_ATTRIBUTE_NAMES) == sorted(C.ATTRIBUTE_NAMES)
    assert tuple(splits.mini_train) == E.MINI_TRAIN_SCENES and tuple(splits.mini_val) == E.MINI_VAL_SCENES
    for det in DETECTION_CLASSES:
        assert category_to_detection_name(C.DETECTION_CLASS_TO_CATEGORY[det]) == det
    assert C.attribute_for("car", 5.0) == "vehicle.moving" and C.attribute_for("truck", 0.0) == "vehicle.parked"
    assert C.attribute_for("bicycle", 0.0) == "cycle.without_rider"
    assert C.attribute_for("motorcycle", 8.0) == "cycle.with_rider"
    assert C.attribute_for("pedestrian", 1.2) == "pedestrian.moving"
    assert C.attribute_for("pedestrian", 0.0) == "pedestrian.standing"
    assert C.attribute_for("barrier", 3.0) == "" and C.attribute_for("traffic_cone", 0.0) == ""
    with pytest.raises(ValueError, match="detection_class"):
        C.attribute_for("tram", 1.0)


# ----------------------------------------------------------------------------- geometry


def test_get_sample_data_returns_our_lidar_frame_boxes(export):
    nusc = export["nusc"]
    for key, f in export["frames"].items():
        sample = nusc.get("sample", export["tokens"][key])
        _, boxes, _ = nusc.get_sample_data(sample["data"]["LIDAR_TOP"])
        ours = f["boxes"].astype(np.float64)
        assert len(boxes) == len(ours) > 0
        centre = np.array([b.center for b in boxes])
        lwh = np.array([[b.wlh[1], b.wlh[0], b.wlh[2]] for b in boxes])
        yaw = np.array([b.orientation.yaw_pitch_roll[0] for b in boxes])
        np.testing.assert_allclose(centre, ours[:, :3], atol=1e-4)
        np.testing.assert_allclose(lwh, ours[:, 3:6], atol=1e-4)
        np.testing.assert_allclose(_wrap(yaw - ours[:, 6]), 0.0, atol=1e-4)
        names = [category_to_detection_name(nusc.get("sample_annotation", b.token)["category_name"]) for b in boxes]
        assert names == [DETECTION_CLASSES[c] for c in f["box_labels"]]
        anns = [nusc.get("sample_annotation", b.token) for b in boxes]
        assert [a["num_lidar_pts"] for a in anns] == f["num_lidar_pts"].tolist()
        for a, cls, v in zip(anns, f["box_labels"], f["boxes"][:, 7:9]):
            attr = C.attribute_for(DETECTION_CLASSES[cls], float(np.hypot(*v)))
            assert [nusc.get("attribute", t)["name"] for t in a["attribute_tokens"]] == ([attr] if attr else [])
            assert a["visibility_token"] in {"1", "2", "3", "4"}


def test_instances_link_consecutive_samples(export):
    nusc, frames = export["nusc"], export["frames"]
    for s, _ in SCENES:
        anns = [{int(i): t for i, t in zip(frames[(s, k)]["box_instance_ids"],
                                           nusc.get("sample", export["tokens"][(s, k)])["anns"])}
                for k in range(FRAMES)]
        for inst in set(anns[0]) & set(anns[1]):
            a0, a1 = nusc.get("sample_annotation", anns[0][inst]), nusc.get("sample_annotation", anns[1][inst])
            assert a0["next"] == a1["token"] and a1["prev"] == a0["token"]
            assert a0["instance_token"] == a1["instance_token"]
            inst_row = nusc.get("instance", a0["instance_token"])
            assert inst_row["first_annotation_token"] == a0["token"] and inst_row["nbr_annotations"] == 2
    assert len({a["instance_token"] for a in nusc.sample_annotation}) == len(nusc.instance)


def test_box_velocity_equals_world_velocity(export):
    nusc, world = export["nusc"], export["world"]
    checked = 0
    for (s, k), f in export["frames"].items():
        straight = world.layout(SEED, s).road.curvature == 0.0
        _, lidar2ego, ego2global = _lidar_calib(nusc, export["tokens"][(s, k)])
        rot = (ego2global @ lidar2ego)[:2, :2]
        for tok, v in zip(nusc.get("sample", export["tokens"][(s, k)])["anns"], f["boxes"][:, 7:9]):
            vel = nusc.box_velocity(tok)[:2]
            if np.isnan(vel).any():
                continue  # instance seen in one frame only
            expected = rot @ v.astype(np.float64)
            tol = 1e-4 if straight else 2e-2 * np.linalg.norm(expected) + 1e-4  # one-sided chord on a curve
            np.testing.assert_allclose(vel, expected, atol=tol)
            checked += straight and np.linalg.norm(expected) > 1.0
    assert checked >= 5  # moving objects on straight roads were compared exactly


def test_points_and_lidarseg_round_trip(export):
    nusc, root = export["nusc"], Path(export["root"])
    mapper = LidarsegClassMapper(nusc)
    for key, f in export["frames"].items():
        sd_token = nusc.get("sample", export["tokens"][key])["data"]["LIDAR_TOP"]
        sd = nusc.get("sample_data", sd_token)
        assert sd["filename"].startswith("samples/LIDAR_TOP/") and sd["filename"].endswith(".pcd.bin")
        pc = LidarPointCloud.from_file(str(root / sd["filename"]))
        np.testing.assert_array_equal(pc.points.T, f["points"][:, :4])
        # nuScenes' own file columns x, y, z, intensity, ring = the world's columns 0-3 and ring
        raw = np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)
        assert f["points"].shape[1] == 6 and np.all(f["points"][:, TIME_LAG] == 0)
        np.testing.assert_array_equal(raw, f["points"][:, [0, 1, 2, 3, RING]])
        assert len(np.unique(raw[:, 4])) > 10  # the ring index, not the zero time lag
        seg = nusc.get("lidarseg", sd_token)
        fine = np.fromfile(root / seg["filename"], dtype=np.uint8)
        assert len(fine) == len(f["points"])
        np.testing.assert_array_equal(mapper.convert_label(fine), f["point_labels"])


def test_cameras_give_our_lidar2img_and_images(export):
    nusc, root, world = export["nusc"], Path(export["root"]), export["world"]
    H, W = world.image_size
    for key, f in export["frames"].items():
        sample = nusc.get("sample", export["tokens"][key])
        _, lidar2ego, ego2global = _lidar_calib(nusc, sample["token"])
        for i, cam in enumerate(world.camera_names):
            sd = nusc.get("sample_data", sample["data"][cam])
            cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            pose = nusc.get("ego_pose", sd["ego_pose_token"])
            np.testing.assert_allclose(_transform(pose["translation"], pose["rotation"]), ego2global, atol=1e-9)
            K = np.eye(4)
            K[:3, :3] = np.array(cs["camera_intrinsic"])
            cam2ego = _transform(cs["translation"], cs["rotation"])
            l2i = K @ np.linalg.inv(cam2ego) @ lidar2ego
            np.testing.assert_allclose(l2i, f["lidar2img"][i], rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(np.linalg.inv(lidar2ego) @ cam2ego, f["cam2lidar"][i], atol=1e-6)
            assert (sd["width"], sd["height"]) == (W, H)
            img = np.asarray(Image.open(root / sd["filename"]).convert("RGB")).astype(np.float64)
            assert img.shape == (H, W, 3)
            ours = f["images"][i].transpose(1, 2, 0).astype(np.float64)
            err, swapped = np.abs(img - ours).mean(), np.abs(img - ours[..., ::-1]).mean()
            assert err < 8.0 and err < swapped  # JPEG is lossy; RGB (not BGR) order


def test_lidar_calibration_and_ego_pose_on_the_map(export):
    nusc, world = export["nusc"], export["world"]
    for key, f in export["frames"].items():
        sample = nusc.get("sample", export["tokens"][key])
        _, lidar2ego, ego2global = _lidar_calib(nusc, sample["token"])
        np.testing.assert_allclose(lidar2ego, E.lidar_to_ego(world.lidar_height), atol=1e-12)
        assert not np.allclose(lidar2ego[:3, :3], np.eye(3))  # a non-trivial mount
        assert abs(ego2global[2, 3]) < 1e-9  # ego origin on the road surface
        # LiDAR pose = world pose shifted by the scene's offset
        delta = ego2global @ lidar2ego @ np.linalg.inv(f["lidar2world"])
        np.testing.assert_allclose(delta[:3, :3], np.eye(3), atol=1e-9)
        log = nusc.get("log", nusc.get("scene", sample["scene_token"])["log_token"])
        mask = nusc.get("map", log["map_token"])["mask"]
        assert mask.is_on_mask(ego2global[0, 3], ego2global[1, 3])
        # 40 m to the ego's left is off the road (half width 7 m)
        assert not mask.is_on_mask(ego2global[0, 3] + 40 * ego2global[0, 1], ego2global[1, 3] + 40 * ego2global[1, 1])


def test_mini_splits_select_the_exported_scenes(export):
    nusc, tokens = export["nusc"], export["tokens"]
    train = {tokens[(s, k)] for s, _ in SCENES[:2] for k in range(FRAMES)}
    val = {tokens[(SCENES[2][0], k)] for k in range(FRAMES)}
    assert set(load_gt(nusc, "mini_train", DetectionBox, verbose=False).sample_tokens) == train
    assert set(load_gt(nusc, "mini_val", DetectionBox, verbose=False).sample_tokens) == val


def test_detection_eval_of_ground_truth_is_perfect(export, tmp_path):
    """Our LiDAR-frame boxes, taken to the global frame through the export's calibration, as predictions."""
    nusc, frames = export["nusc"], export["frames"]
    results: dict[str, list] = {}
    present = set()
    for k in range(FRAMES):
        token = export["tokens"][(VAL_SCENE_OFFSET, k)]
        f = frames[(VAL_SCENE_OFFSET, k)]
        sd, _, _ = _lidar_calib(nusc, token)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        rows = []
        for b, cls, npts in zip(f["boxes"].astype(np.float64), f["box_labels"], f["num_lidar_pts"]):
            if npts == 0:
                continue  # the devkit drops such GT; a prediction for it would be a false positive
            box = Box(b[:3], [b[4], b[3], b[5]], Quaternion(axis=[0, 0, 1], angle=b[6]), velocity=(b[7], b[8], 0.0))
            box.rotate(Quaternion(cs["rotation"]))
            box.translate(np.array(cs["translation"]))
            box.rotate(Quaternion(pose["rotation"]))
            box.translate(np.array(pose["translation"]))
            name = DETECTION_CLASSES[cls]
            present.add(name)
            # distinct scores: with tied scores the devkit's TP errors sample one match only
            score = 1.0 - 1e-3 * (sum(map(len, results.values())) + len(rows))
            rows.append({"sample_token": token, "translation": box.center.tolist(), "size": box.wlh.tolist(),
                         "rotation": box.orientation.elements.tolist(), "velocity": box.velocity[:2].tolist(),
                         "detection_name": name, "detection_score": score,
                         "attribute_name": C.attribute_for(name, float(math.hypot(b[7], b[8])))})
        results[token] = rows
    assert present == set(DETECTION_CLASSES)  # the val scene holds every class (see SEED)
    meta = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"meta": meta, "results": results}))
    ev = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(path), "mini_val", str(tmp_path / "eval"),
                       verbose=False)
    summary = ev.main(plot_examples=0, render_curves=False)
    assert all(ap == pytest.approx(1.0, abs=1e-9) for ap in summary["mean_dist_aps"].values())
    assert summary["mean_ap"] == pytest.approx(1.0, abs=1e-9)
    assert summary["nd_score"] == pytest.approx(1.0, abs=1e-6)


# ----------------------------------------------------------------------------- helpers, errors, CLI


def test_quaternion_matches_pyquaternion():
    rng = np.random.default_rng(0)
    mats = [Quaternion(rng.normal(size=4)).rotation_matrix for _ in range(20)]
    mats += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]  # trace < 0
    for m in mats:
        q = E.quaternion_wxyz(m)
        np.testing.assert_allclose(Quaternion(q).rotation_matrix, m, atol=1e-12)
        assert q[0] >= 0
    np.testing.assert_allclose(E.quaternion_wxyz(np.diag([-1.0, -1.0, 1.0])), [0, 0, 0, 1], atol=1e-15)


def test_box_visibility_known_answers():
    world = SyntheticWorld(image_size=(32, 56), lidar_azimuth_steps=64)
    rig = world.rig
    box = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3]])  # 10 m ahead of CAM_FRONT
    sky = np.zeros((6, 32, 56), np.float32)
    wall = np.full((6, 32, 56), 2.0, np.float32)  # a surface 2 m in front of every camera
    far = np.full((6, 32, 56), 50.0, np.float32)
    assert E.box_visibility(box, sky, rig.intrinsics, rig.cam2lidar)[0] == 1.0
    assert E.box_visibility(box, far, rig.intrinsics, rig.cam2lidar)[0] == 1.0
    assert E.box_visibility(box, wall, rig.intrinsics, rig.cam2lidar)[0] == 0.0
    assert E.visibility_token(np.array([0.0, 0.39, 0.4, 0.59, 0.6, 0.8, 1.0])).tolist() == \
        ["1", "1", "2", "2", "3", "4", "4"]


def test_bad_arguments_raise(tmp_path):
    world = SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32)
    with pytest.raises(ValueError, match="at most 8 train and 2 val"):
        E.export_nuscenes(tmp_path / "a", world, train_scenes=9, val_scenes=0)
    with pytest.raises(ValueError, match="at most 8 train and 2 val"):
        E.export_nuscenes(tmp_path / "a", world, train_scenes=1, val_scenes=3)
    with pytest.raises(ValueError, match="version='v1.0-test'"):
        E.export_nuscenes(tmp_path / "a", world, version="v1.0-test")
    with pytest.raises(ValueError, match="world"):
        E.export_nuscenes(tmp_path / "a", object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frames_per_scene=0"):
        E.export_nuscenes(tmp_path / "a", world, frames_per_scene=0)
    with pytest.raises(ValueError, match="at least one scene"):
        E.export_nuscenes(tmp_path / "a", world, train_scenes=0, val_scenes=0)
    with pytest.raises(ValueError, match="world.sweeps=3: the nuScenes export writes keyframes only"):
        E.export_nuscenes(tmp_path / "a", SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32, sweeps=3))
    other = tmp_path / "other"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(ValueError, match="not empty"):
        E.export_nuscenes(other, world, train_scenes=1, val_scenes=0, frames_per_scene=1)
    with pytest.raises(ValueError, match="refusing to overwrite"):
        E.export_nuscenes(other, world, train_scenes=1, val_scenes=0, frames_per_scene=1, overwrite=True)
    assert (other / "precious.txt").read_text() == "keep me"
    assert not (tmp_path / "a").exists()


def test_cli_export_overwrite_and_trainval(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["--out", str(out), "--train-scenes", "1", "--val-scenes", "0", "--frames-per-scene", "1",
            "--image-size", "16", "24", "--azimuth-steps", "32"]
    assert E.main(args) == 0
    nusc = NuScenes(VERSION, str(out), verbose=False)
    assert [s["name"] for s in nusc.scene] == ["scene-0061"] and len(nusc.sample) == 1
    sd = nusc.get("sample_data", nusc.sample[0]["data"]["CAM_FRONT"])
    assert Image.open(out / sd["filename"]).size == (24, 16)
    assert E.main([*args, "--frames-per-scene", "2"]) == 2  # refuses the non-empty folder
    assert "overwrite" in capsys.readouterr().err
    assert E.main([*args, "--frames-per-scene", "2", "--overwrite"]) == 0
    assert len(NuScenes(VERSION, str(out), verbose=False).sample) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cli"]  # no partial / old folders left behind

    world = SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32)
    root = E.export_nuscenes(tmp_path / "tv", world, train_scenes=1, val_scenes=1, frames_per_scene=1,
                             version="v1.0-trainval")
    nusc = NuScenes("v1.0-trainval", str(root), verbose=False)
    assert [s["name"] for s in nusc.scene] == [splits.train[0], splits.val[0]]
