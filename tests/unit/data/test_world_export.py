"""The PLY export of one synthetic-world frame: files load in Open3D with the world's numbers, in the LiDAR frame."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from unipad.data import classes as C
from unipad.data.open3d_import import import_open3d
from unipad.data.synthetic import world_export as X
from unipad.data.synthetic.world import SyntheticWorld

SEED, SCENE, FRAME = 0, 1, 1
PALETTE = np.asarray(C.LIDARSEG_PALETTE, dtype=np.uint8)
_NP = {"float": "<f4", "double": "<f8", "uchar": "u1", "char": "i1", "ushort": "<u2", "short": "<i2",
       "uint": "<u4", "int": "<i4"}


def read_ply(path):
    """Comments and elements of a binary little-endian PLY written by ``write_ply`` (lists of fixed length 3)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    comments, elements = [], []
    for line in data[:end].decode().splitlines():
        w = line.split()
        if w[0] == "comment":
            comments.append(line[len("comment "):])
        elif w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property" and w[1] == "list":
            elements[-1][2].extend([(f"{w[4]}_n", _NP[w[2]]), (w[4], _NP[w[3]], 3)])
        elif w[0] == "property":
            elements[-1][2].append((w[2], _NP[w[1]]))
    assert data[:end].decode().startswith("ply\nformat binary_little_endian 1.0\n")
    out, pos = {}, end
    for name, count, fields in elements:
        dt = np.dtype(fields)
        out[name] = np.frombuffer(data, dtype=dt, count=count, offset=pos)
        pos += count * dt.itemsize
    assert pos == len(data)  # nothing missing, nothing left over
    return comments, out


@pytest.fixture(scope="module")
def world():
    return SyntheticWorld(image_size=(16, 24), lidar_azimuth_steps=32, n_objects=10, sweeps=2)


@pytest.fixture(scope="module")
def exported(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    paths = X.export_world_frame(world, SEED, SCENE, FRAME, out, albedo=True)
    return out, {p.name.split("_frame001_")[1]: p for p in paths}, world.frame(SEED, SCENE, FRAME, cameras=False)


def test_files_and_index(exported, world):
    out, files, f = exported
    assert list(files) == ["lidar_points.ply", "lidar_scenery.ply", "lidar_scenery_albedo.ply", "lidar_objects.ply",
                           "lidar_objects_albedo.ply", "lidar_boxes.ply", "index.json"]
    assert all(p.parent == out and p.name.startswith("syn-0-00001_frame001_") for p in files.values())
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in files.values())  # no temp files left
    index = json.loads(files["index.json"].read_text())
    assert [e["file"] for e in index["files"]] == [p.name for p in list(files.values())[:-1]]
    assert index["sample"] == {"scene": "syn-0-00001", "seed": SEED, "scene_index": SCENE, "frame": FRAME,
                               "timestamp": f["timestamp"]}
    assert "LiDAR frame" in index["frame"] and index["world_config_hash"] == world.config_hash()
    np.testing.assert_array_equal(index["lidar2world"], f["lidar2world"])
    assert index["palette"]["car"] == list(C.LIDARSEG_PALETTE[C.SEG_INDEX["car"]])
    assert [b["class"] for b in index["boxes"]] == [C.DETECTION_CLASSES[i] for i in f["box_labels"]]
    np.testing.assert_allclose([b["box"] for b in index["boxes"]], f["boxes"], atol=1e-4)
    for name in files:
        if name.endswith(".ply"):
            comments, _ = read_ply(files[name])
            assert comments[0] == f"frame: {X.FRAME_NOTE}" and "syn-0-00001 frame 1" in comments[1]


def test_points_round_trip(exported, world):
    _, files, f = exported
    o3d = import_open3d()
    pc = o3d.io.read_point_cloud(str(files["lidar_points.ply"]))
    p, lab = f["points"], f["point_labels"]
    assert len(pc.points) == len(p) and (lab == 0).sum() > 0  # the second sweep is unlabelled
    np.testing.assert_array_equal(np.asarray(pc.points), p[:, :3].astype(np.float64))
    np.testing.assert_allclose(np.asarray(pc.colors), PALETTE[lab] / 255.0, atol=1e-6)
    t = o3d.t.io.read_point_cloud(str(files["lidar_points.ply"])).point  # every property, by name
    np.testing.assert_array_equal(t.label.numpy()[:, 0], lab)
    np.testing.assert_array_equal(t.instance.numpy()[:, 0], f["point_instances"])
    np.testing.assert_array_equal(t.intensity.numpy()[:, 0], p[:, 3])
    np.testing.assert_array_equal(t.time_lag.numpy()[:, 0], p[:, 4])
    np.testing.assert_array_equal(t.ring.numpy()[:, 0], p[:, 5])
    # known answer in the LiDAR frame: the road is the plane z = -lidar_height
    road = (lab == C.SEG_INDEX["driveable_surface"])
    assert road.sum() > 50
    np.testing.assert_allclose(np.asarray(pc.points)[road, 2], -world.lidar_height, atol=1e-4)


def test_scenery_mesh_is_the_layout_in_the_lidar_frame(exported, world):
    _, files, f = exported
    o3d = import_open3d()
    lay = world.layout(SEED, SCENE)
    st = world.frame_state(SEED, SCENE, FRAME)
    m = o3d.io.read_triangle_mesh(str(files["lidar_scenery.ply"]))
    v = np.asarray(m.vertices)
    assert len(v) == len(lay.static_mesh.vertices) and len(m.triangles) == len(lay.static_mesh.triangles)
    world_v = v @ f["lidar2world"][:3, :3].T + f["lidar2world"][:3, 3]  # back to the road frame
    np.testing.assert_allclose(world_v, lay.static_mesh.vertices, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(m.triangles), lay.static_mesh.triangles)
    np.testing.assert_allclose(st.vertices[: len(v)], v, atol=1e-4)  # FrameState.vertices: the same placement
    # colours: every vertex has its triangles' class colour; per-face labels / colours in the file
    _, el = read_ply(files["lidar_scenery.ply"])
    np.testing.assert_array_equal(el["face"]["label"], lay.static_mesh.tri_label)
    rgb = np.stack([el["face"][c] for c in ("red", "green", "blue")], 1)
    np.testing.assert_array_equal(rgb, PALETTE[lay.static_mesh.tri_label])
    vc = np.round(np.asarray(m.vertex_colors) * 255).astype(np.uint8)
    for k in range(3):
        np.testing.assert_array_equal(vc[lay.static_mesh.triangles[:, k]], rgb)
    alb = o3d.io.read_triangle_mesh(str(files["lidar_scenery_albedo.ply"]))
    expect = np.round(lay.static_mesh.tri_albedo * 255).astype(np.uint8)
    np.testing.assert_array_equal(np.round(np.asarray(alb.vertex_colors) * 255)[lay.static_mesh.triangles[:, 0]],
                                  expect)


def test_objects_sit_in_their_boxes(exported, world):
    _, files, f = exported
    o3d = import_open3d()
    m = o3d.io.read_triangle_mesh(str(files["lidar_objects.ply"]))
    _, el = read_ply(files["lidar_objects.ply"])
    v, tri = np.asarray(m.vertices), np.asarray(m.triangles)
    inst = el["face"]["instance"]
    assert len(tri) == len(world.layout(SEED, SCENE).object_mesh.triangles)
    ls = o3d.io.read_line_set(str(files["lidar_boxes.ply"]))
    corners = np.asarray(ls.points).reshape(-1, 8, 3)
    assert len(corners) == len(f["boxes"]) and len(ls.lines) == 14 * len(f["boxes"])
    np.testing.assert_allclose(corners.mean(axis=1), f["boxes"][:, :3], atol=1e-4)  # known answer: the centre
    seg = np.asarray(C.DETECTION_TO_LIDARSEG)[f["box_labels"]]
    np.testing.assert_allclose(np.asarray(ls.colors), np.repeat(PALETTE[seg], 14, 0) / 255.0, atol=1e-6)
    for b, i, s in zip(f["boxes"].astype(np.float64), f["box_instance_ids"], seg):
        faces = inst == i
        assert faces.any() and (el["face"]["label"][faces] == s).all()
        d = v[np.unique(tri[faces])] - b[:3]
        c, sn = np.cos(b[6]), np.sin(b[6])
        local = np.abs(np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1], d[:, 2]], 1))
        assert (local <= b[3:6] / 2 + 1e-3).all()  # inside its box ...
        assert np.isclose(local[:, 2].max(), b[5] / 2, atol=1e-3)  # ... and as tall as it
    # the cross on the front face joins corners 1-7 and 3-5 (x = +l/2)
    lines = np.asarray(ls.lines)[:14]
    assert {(1, 7), (3, 5)} <= set(map(tuple, lines))


def test_radius_crops_meshes_only(world, tmp_path):
    paths = X.export_world_frame(world, SEED, SCENE, FRAME, tmp_path, radius=20.0)
    o3d = import_open3d()
    m = o3d.io.read_triangle_mesh(str(paths[1]))
    v, tri = np.asarray(m.vertices), np.asarray(m.triangles)
    assert 0 < len(tri) < len(world.layout(SEED, SCENE).static_mesh.triangles)
    assert (np.hypot(v[:, 0], v[:, 1])[tri] <= 20.0 + 1e-4).any(axis=1).all()
    assert len(o3d.io.read_point_cloud(str(paths[0])).points) == len(world.frame(SEED, SCENE, FRAME, False)["points"])
    with pytest.raises(ValueError, match="radius=-1"):
        X.export_world_frame(world, SEED, SCENE, FRAME, tmp_path, radius=-1)


def test_shared_vertex_of_two_colours_is_split(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    tri = np.array([[0, 1, 2], [1, 3, 2]])
    colour = PALETTE[[4, 16]]
    _, nv, nt = X._mesh_ply(tmp_path / "m.ply", v, tri, colour, {}, [])
    m = import_open3d().io.read_triangle_mesh(str(tmp_path / "m.ply"))
    assert (nv, nt) == (6, 2) and len(m.vertices) == 6
    np.testing.assert_allclose(np.asarray(m.vertex_colors), np.repeat(colour, 3, 0) / 255.0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(m.vertices)[np.asarray(m.triangles)], v[tri])


def test_bad_arguments(world, tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="out_dir=.*expected a folder"):
        X.export_world_frame(world, 0, 0, 0, tmp_path / "file")
    with pytest.raises(ValueError, match="frame=-1"):
        X.export_world_frame(world, 0, 0, -1, tmp_path)
    with pytest.raises(ValueError, match="frame=100000: the ego"):
        X.export_world_frame(world, 0, 0, 100000, tmp_path / "new")
    assert not (tmp_path / "new").exists()


def test_cli(tmp_path, capsys):
    assert X.main(["--out", str(tmp_path), "--scene", "2", "--azimuth-steps", "16"]) == 0
    assert "syn-0-00002_frame000_index.json" in capsys.readouterr().out
    assert (tmp_path / "syn-0-00002_frame000_lidar_boxes.ply").is_file()
    for argv, expect in ((["--out", str(tmp_path), "--frame", "x"], "argument --frame: expected a non-negative"),
                         (["--frame", "1"], "argument --out: expected an output folder"),
                         (["--out", str(tmp_path), "--radius", "0"], "argument --radius: expected a positive float"),
                         (["--out", str(tmp_path), "--frame", "100000"], "frame=100000"),
                         (["--out", str(tmp_path / "new" / "deeper"), "--frame", "100000"], "frame=100000"),
                         (["--out", str(tmp_path / "syn-0-00002_frame000_index.json" / "x")],
                          r"--out=.*/x: .*_index.json is a file, not a folder; expected a writable folder")):
        assert X.main(argv) == 2
        err = capsys.readouterr().err
        assert re.match(f"error: {expect}", err) and err.count("\n") == 1, err
    assert not (tmp_path / "new").exists()  # a refused export creates no folder


def test_cli_bad_input_subprocess(tmp_path):
    r = subprocess.run([sys.executable, "-m", "unipad.data.synthetic.world_export", "--out", str(tmp_path),
                        "--seed", "-3"], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == ["error: argument --seed: expected a non-negative integer, got '-3'"]


def test_palette():
    assert len(C.LIDARSEG_PALETTE) == len(C.LIDARSEG_CLASSES) == 17
    assert len(set(C.LIDARSEG_PALETTE)) == 17 and all(0 <= v <= 255 for c in C.LIDARSEG_PALETTE for v in c)
    r, g, b = C.LIDARSEG_PALETTE[C.LIDARSEG_IGNORE]
    assert r == g == b  # ignore is grey
