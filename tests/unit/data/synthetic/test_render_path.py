"""The fast camera render path (#21) against the frozen whole-image reference, and the frame cache key.

The fast path (chunked, channel-first, hits-only shading with shared hash terms) is meant to be
bit-identical to the reference: every comparison here is exact.
"""
from __future__ import annotations

import numpy as np
import pytest

from unipad.data.synthetic import sensors as S
from unipad.data.synthetic import world as world_module
from unipad.data.synthetic.dataset import SyntheticDataset
from unipad.data.synthetic.world import SyntheticWorld

from . import reference_shading as ref
from .conftest import H, W  # the fixtures `world` and `states` are the folder's (conftest.py)


def _textures_seen(world, states) -> set[int]:
    seen = set()
    for st in states:
        rays = world.rig.camera_rays(range(6))
        prim = st.scene.cast_rays(rays)["prim"]
        seen |= set(np.unique(st.scene.attrs.texture[prim[prim >= 0]]).tolist())
    return seen


def test_frames_cover_every_texture(world, states):
    assert _textures_seen(world, states) == set(range(10))


@pytest.mark.parametrize("shadows", [True, False])
def test_render_equals_reference(world, states, shadows):
    for st in states:
        images, depth = S.render_cameras(st.scene, world.rig, st.sun, shadows)
        ref_images, ref_depth = ref.render_cameras(st.scene, world.rig, st.sun, shadows)
        assert images.dtype == np.uint8 and images.shape == (6, 3, H, W)
        np.testing.assert_array_equal(depth, ref_depth)
        np.testing.assert_array_equal(images, ref_images)


def test_render_chunking_and_camera_groups_do_not_change_the_output(world, states, monkeypatch):
    st = states[1]
    images, depth = S.render_cameras(st.scene, world.rig, st.sun)
    monkeypatch.setattr(S, "SHADE_CHUNK", 997)  # chunks that straddle rows, hits and sky
    for per_cast in (1, 2 * H * W, 10**9):  # one camera, two cameras, all six per raycast
        im2, d2 = S.render_cameras(st.scene, world.rig, st.sun, max_rays_per_cast=per_cast)
        np.testing.assert_array_equal(im2, images)
        np.testing.assert_array_equal(d2, depth)


def test_camera_rays_equal_reference(world):
    rays = world.rig.camera_rays(range(6))
    for cam in range(6):
        origin, dirs = ref.pixel_rays(world.rig, cam)
        block = rays[cam * H * W:(cam + 1) * H * W]
        np.testing.assert_array_equal(block[:, 3:], dirs)
        np.testing.assert_array_equal(block[:, :3], np.broadcast_to(origin.astype(np.float32), (H * W, 3)))
        o2, d2 = world.rig.pixel_rays(cam)
        np.testing.assert_array_equal(d2, dirs)
        np.testing.assert_array_equal(o2, origin)


def test_value_noise_and_texcoords_equal_reference(states):
    rng = np.random.default_rng(0)
    x = rng.uniform(-300, 300, 5000).astype(np.float32)
    y = rng.uniform(-300, 300, 5000).astype(np.float32)
    seed = rng.integers(0, 2**40, 5000)
    np.testing.assert_array_equal(S.value_noise(x, y, seed), ref.value_noise(x, y, seed))
    np.testing.assert_array_equal(S._hash(seed, np.floor(x), np.floor(y)), ref.hash01(seed, np.floor(x), np.floor(y)))
    scene = states[0].scene
    prim = rng.integers(0, len(scene.attrs.triangles), 5000)
    uv = rng.uniform(0, 0.5, (5000, 2)).astype(np.float32)
    np.testing.assert_array_equal(scene.texcoords(prim, uv).T, ref.texcoords(scene.attrs, prim, uv))


def test_cache_key_follows_the_generated_data(world, monkeypatch):
    def key(w):
        return SyntheticDataset(w, seed=0, scenes=[0], frames_per_scene=1, cache_dir="/unused").cache_path(0, 0)

    base = key(world)
    assert key(SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=60, raycast_threads=0)) == base
    assert key(SyntheticWorld(image_size=(H, W), lidar_azimuth_steps=256, n_objects=60, shadows=False)) != base
    monkeypatch.setattr(world_module, "GENERATOR_VERSION", world_module.GENERATOR_VERSION + 1)
    assert key(world) != base  # a change of the generated data bumps GENERATOR_VERSION: old files are not read
