"""The compiled camera path (#37): projection raycaster and sun grid against Open3D, compiled shading against numpy.

- shading: ``shade_camera`` (C) is bit-identical to the numpy ``shade_rays`` on the same hits;
- ``cast_cameras`` (raster) equals Open3D's first hits up to float32 rounding, except where coincident
  surfaces tie; ``SunGrid`` equals Open3D's occlusion test; known answers on one triangle;
- ``SyntheticWorld(camera_raycaster=...)`` keys the cache, and falls back to Open3D without the kernels.
"""
from __future__ import annotations

import numpy as np
import pytest

from unipad.data.synthetic import sensors as S
from unipad.data.synthetic.world import SyntheticWorld

# the render-path tests' world and scene states (every texture in view)
from .conftest import H, W  # the fixtures `world` and `states` are the folder's (conftest.py)

pytestmark = pytest.mark.skipif(not S.KERNELS.available(), reason="no C compiler for the camera kernels")


def _without_kernels(monkeypatch) -> None:
    monkeypatch.setattr(S.KERNELS, "lib", None)  # available() is False: Open3D and the numpy shading
    assert not S.KERNELS.available()


@pytest.mark.parametrize("shadows", [True, False])
def test_compiled_shading_equals_numpy(world, states, shadows, monkeypatch):
    """Same Open3D hits, shaded in C (one pass per camera) and by the chunked numpy code: bit-identical."""
    for st in states:
        images, depth = S.render_cameras(st.scene, world.rig, st.sun, shadows, raycaster="open3d")
        with monkeypatch.context() as m:
            _without_kernels(m)
            ref_images, ref_depth = S.render_cameras(st.scene, world.rig, st.sun, shadows, raycaster="open3d")
        np.testing.assert_array_equal(depth, ref_depth)
        np.testing.assert_array_equal(images, ref_images)


def _one_triangle_scene(vertices) -> S.MeshScene:
    attrs = S.SurfaceAttributes(
        triangles=np.array([[0, 1, 2]]), tri_tex=np.zeros((1, 3, 3), np.float32), label=np.array([1]),
        instance=np.array([0]), albedo=np.full((1, 3), 0.5, np.float32), texture=np.array([S.TEX_PLAIN]),
        reflect=np.array([0.1], np.float32), seed=np.array([0]))
    return S.MeshScene(np.asarray(vertices, dtype=np.float64), attrs)


def test_cast_cameras_known_answers():
    rig = S.CameraRig.make((12, 20), 70.0, 110.0)
    # CAM_FRONT sits at x = 0.76 looking along +x: a wall 10 m ahead covering the whole view
    wall = _one_triangle_scene([[10.76, -50, -50], [10.76, 50, -50], [10.76, 0, 50]])
    hit = S.cast_cameras(wall, rig, [0], rig.camera_rays([0]))
    assert (hit["prim"] == 0).all()
    np.testing.assert_allclose(hit["t_hit"], 10.0, rtol=1e-6)  # camera z-depth (directions have z_cam = 1)
    np.testing.assert_array_equal(hit["normal"], np.broadcast_to(np.float32([1, 0, 0]), (12 * 20, 3)))
    ref = wall.cast_rays(rig.camera_rays([0]))
    np.testing.assert_allclose(hit["uv"], ref["uv"], atol=1e-5)
    # CAM_BACK looks along -x: the wall is behind it
    back = S.cast_cameras(wall, rig, [3], rig.camera_rays([3]))
    assert (back["prim"] == -1).all() and np.isinf(back["t_hit"]).all() and not back["normal"].any()
    # a ground triangle reaching behind the camera (clipped at the camera plane), seen in its lower half
    ground = _one_triangle_scene([[-20, -30, -1.5], [40, -30, -1.5], [10, 60, -1.5]])
    for cam in range(6):
        rays = rig.camera_rays([cam])
        hit, ref = S.cast_cameras(ground, rig, [cam], rays), ground.cast_rays(rays)
        np.testing.assert_array_equal(hit["prim"], ref["prim"])
        ok = ref["prim"] >= 0
        assert ok.any()
        np.testing.assert_allclose(hit["t_hit"][ok], ref["t_hit"][ok], rtol=1e-5)


def test_sun_grid_known_answers_and_open3d():
    roof = _one_triangle_scene([[-10, -10, 5], [10, -10, 5], [0, 10, 5]])
    for sun in ([0, 0, 1], [0.6, 0.0, 0.8]):
        sun = np.float32(sun)
        rays = np.zeros((3, 6), np.float32)
        rays[:, :3] = [[0, 0, 0], [0, 0, 6], [100, 0, 0]]  # under the roof, above it, beside it
        rays[:, 3:] = sun
        with S.SunGrid(roof, sun) as grid:
            np.testing.assert_array_equal(grid.occluded_rays(rays), [True, False, False])
            rng = np.random.default_rng(0)
            many = np.empty((4000, 6), np.float32)
            many[:, :3] = rng.uniform([-15, -15, 0], [15, 15, 6], (4000, 3))
            many[:, 3:] = sun
            occ = grid.occluded_rays(many)
            np.testing.assert_array_equal(occ, roof.occluded_rays(many))
            assert 0.1 < occ.mean() < 0.9


def test_raster_equals_open3d_within_tolerance(world, states):
    """First hits of every camera of four frames: the same surface to float32 rounding, except coincident ones."""
    n = same = 0
    for st in states:
        rays = world.rig.camera_rays(range(6))
        hit, ref = S.cast_cameras(st.scene, world.rig, range(6), rays), st.scene.cast_rays(rays)
        np.testing.assert_array_equal(hit["prim"] >= 0, ref["prim"] >= 0)  # sky is sky
        eq = (hit["prim"] == ref["prim"]) & (ref["prim"] >= 0)
        n, same = n + (ref["prim"] >= 0).sum(), same + eq.sum()
        np.testing.assert_allclose(hit["t_hit"][eq], ref["t_hit"][eq], rtol=1e-5)
        np.testing.assert_allclose(hit["uv"][eq], ref["uv"][eq], atol=1e-3)
        np.testing.assert_allclose(hit["normal"][eq], ref["normal"][eq], atol=1e-5)
        tie = (hit["prim"] != ref["prim"]) & (ref["prim"] >= 0)  # another triangle at the same depth
        np.testing.assert_allclose(hit["t_hit"][tie], ref["t_hit"][tie], rtol=1e-5)
    assert same / n > 0.995


def test_raster_frames_close_to_open3d_frames(world, states):
    """Whole renders (camera hits and shadow rays compiled vs Open3D): <= 0.5 % of the uint8 values differ."""
    for st in states:
        images, depth = S.render_cameras(st.scene, world.rig, st.sun, raycaster="raster")
        ref_images, ref_depth = S.render_cameras(st.scene, world.rig, st.sun, raycaster="open3d")
        np.testing.assert_array_equal(depth == 0, ref_depth == 0)
        np.testing.assert_allclose(depth, ref_depth, rtol=1e-5)
        assert np.mean(images != ref_images) <= 5e-3
        # the shadow test alone: the grid agrees with Open3D on these frames' shadow rays
        rays = world.rig.camera_rays(range(6))
        hit = st.scene.cast_rays(rays)
        ok = np.isfinite(hit["t_hit"])
        lit = np.empty(len(rays), np.int64)
        shadow = np.empty((len(rays), 6), np.float32)
        lam = np.empty(len(rays), np.float32)
        n_lit = S.KERNELS.lib.shade_prepare(*(S._ptr(a) for a in (rays, hit["t_hit"], ok, hit["normal"],
                                                                   st.sun.astype(np.float32))), len(rays),
                                            S._ptr(lam), S._ptr(lit), S._ptr(shadow))
        with S.SunGrid(st.scene, st.sun) as grid:
            assert np.mean(grid.occluded_rays(shadow[:n_lit]) != st.scene.occluded_rays(shadow[:n_lit])) <= 1e-4


def test_world_camera_raycaster_keys_the_data_and_falls_back(world, monkeypatch):
    assert world.camera_raycaster == "raster"
    o3d = SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=60, camera_raycaster="open3d")
    assert o3d.config()["camera_raycaster"] == "open3d" and o3d.config_hash() != world.config_hash()
    with pytest.raises(ValueError, match="camera_raycaster='embree'"):
        SyntheticWorld(image_size=(H, W), camera_raycaster="embree")
    with pytest.raises(ValueError, match="raycaster='x'"):
        S.render_cameras(o3d.frame_state(0, 0, 0).scene, o3d.rig, np.float32([0, 0, 1]), raycaster="x")
    _without_kernels(monkeypatch)  # no compiler: "raster" renders what "open3d" renders
    a, b = world.frame(0, 1, 3), o3d.frame(0, 1, 3)
    np.testing.assert_array_equal(a["images"], b["images"])
    np.testing.assert_array_equal(a["depth_maps"], b["depth_maps"])
