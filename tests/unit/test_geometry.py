import math

import pytest
import torch

from unipad.geometry import VolumeGrid, inside_box, lidar_depth_image, make_lidar2img, project_points, voxelize


def test_grid_shape_and_centres():
    g = VolumeGrid([-54, -54, -5, 54, 54, 3], [0.6, 0.6, 1.6])
    assert g.shape_xyz == (180, 180, 5)
    assert g.shape_zyx == (5, 180, 180)
    c = g.voxel_centres()
    assert c.shape == (5, 180, 180, 3)
    assert torch.allclose(c[0, 0, 0], torch.tensor([-53.7, -53.7, -4.2]))
    assert torch.allclose(c[4, 179, 179], torch.tensor([53.7, 53.7, 2.2]))
    # the centre of voxel (z, y, x) has continuous index (x, y, z)
    idx = g.to_index(c[2, 7, 11])
    assert torch.allclose(idx, torch.tensor([11.0, 7.0, 2.0]), atol=1e-4)
    assert g.scene_scale == pytest.approx(1 / 54)


@pytest.mark.parametrize(
    "rng,size,match",
    [
        ([-54, -54, -5, 54, 54, 3], [0.7, 0.6, 1.6], "voxel_size.x=0.7 does not divide"),
        ([-54, -54, -5, 54, 54, 3], [0.6, 0.6, 0], "voxel_size.z=0.0"),
        ([-54, -54, 5, 54, 54, 3], [0.6, 0.6, 1.6], "pc_range.z"),
        ([-54, -54, 54, 54, 3], [0.6, 0.6, 1.6], "pc_range: expected 6"),
    ],
)
def test_grid_rejects_bad_values(rng, size, match):
    with pytest.raises(ValueError, match=match):
        VolumeGrid(rng, size)


def test_voxel_coords_and_voxelize_mean():
    g = VolumeGrid([0, 0, 0, 4, 4, 2], [1, 1, 1])
    pts = torch.tensor(
        [[0.5, 0.5, 0.5, 1.0], [0.7, 0.2, 0.1, 3.0], [3.5, 2.5, 1.5, 5.0], [9.0, 0.0, 0.0, 7.0], [1.5, 1.5, 0.5, 2.0]]
    )
    batch = torch.tensor([0, 0, 0, 0, 1])
    zyx, inside = g.voxel_coords(pts[:, :3])
    assert inside.tolist() == [True, True, True, False, True]
    assert zyx[2].tolist() == [1, 2, 3]
    v = voxelize(pts, batch, g, batch_size=2)
    assert v.coords.tolist() == [[0, 0, 0, 0], [0, 1, 2, 3], [1, 0, 1, 1]]
    assert torch.allclose(v.features[0], torch.tensor([0.6, 0.35, 0.3, 2.0]))
    assert v.spatial_shape == (2, 4, 4)


def test_ray_clip_slab():
    g = VolumeGrid([-10, -10, -2, 10, 10, 2], [1, 1, 1])
    o = torch.tensor([[0.0, 0, 0], [-20, 0, 0], [0, 0, 5]])
    d = torch.tensor([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]])
    tn, tf = g.ray_clip(o, d)
    assert tn.tolist()[:2] == [0.0, 10.0]
    assert tf.tolist()[:2] == [10.0, 30.0]
    assert tf[2] < tn[2]  # misses: above the box
    diag = torch.tensor([[1.0, 1.0, 0.0]]) / math.sqrt(2)
    tn, tf = g.ray_clip(torch.zeros(1, 3), diag)
    assert tf.item() == pytest.approx(10 * math.sqrt(2), rel=1e-5)


def test_projection_lands_on_pixel():
    # camera 2 m behind the LiDAR looking along +x (OpenCV: z forward = +x, x right = -y, y down = -z)
    cam2lidar = torch.eye(4)
    cam2lidar[:3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    cam2lidar[:3, 3] = torch.tensor([-2.0, 0, 0])
    K = torch.tensor([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    l2i = make_lidar2img(K, cam2lidar)
    pts = torch.tensor([[8.0, 0.0, 0.0], [8.0, -1.0, 0.5]])
    uv, z = project_points(pts, l2i)
    assert torch.allclose(z, torch.tensor([10.0, 10.0]))
    assert torch.allclose(uv[0], torch.tensor([64.0, 48.0]))
    # 1 m to the right (-y) at 10 m -> +10 px in u; 0.5 m up -> -5 px in v
    assert torch.allclose(uv[1], torch.tensor([74.0, 43.0]), atol=1e-4)


def test_inside_box_is_strict_and_open_without_grid():
    g = VolumeGrid([-1, -1, -1, 1, 1, 1], [0.5, 0.5, 0.5])
    xyz = torch.tensor([[[0.0, 0.0, 0.0], [0.99, -0.99, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, -1.5]]])
    assert inside_box(g, xyz).tolist() == [[True, True, False, False]]
    assert inside_box(None, xyz).shape == (1, 4) and inside_box(None, xyz).all()


def test_lidar_depth_image_keeps_the_nearest_point_per_pixel():
    # the camera of test_projection_lands_on_pixel (10 m ahead: 1 m -> 10 px), one view per frame, 96 x 128
    cam2lidar = torch.eye(4)
    cam2lidar[:3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    cam2lidar[:3, 3] = torch.tensor([-2.0, 0, 0])
    K = torch.tensor([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    l2i = make_lidar2img(K, cam2lidar).expand(2, 1, 4, 4)
    pts = torch.tensor([
        [8.0, -0.05, -0.05],     # frame 0: pixel centre (row 48, col 64), z = 10
        [3.0, -0.025, -0.025],   # frame 0: same pixel, z = 5 (nearer: wins)
        [8.0, -1.05, 0.45],      # frame 0: row 43, col 74, z = 10
        [-5.0, 0.0, 0.0],        # frame 0: behind the camera
        [8.0, -10.0, 0.0],       # frame 0: right of the image
        [18.0, -0.1, -0.1],      # frame 1: row 48, col 64, z = 20
    ])
    points = torch.cat([pts, torch.ones(len(pts), 1)], 1)  # an intensity column is ignored
    depth = lidar_depth_image(points, torch.tensor([0, 0, 0, 0, 0, 1]), l2i, (96, 128))
    assert depth.shape == (2, 1, 96, 128)
    assert depth[0, 0, 48, 64].item() == pytest.approx(5.0) and depth[0, 0, 43, 74].item() == pytest.approx(10.0)
    assert depth[1, 0, 48, 64].item() == pytest.approx(20.0)
    assert int((depth[0] > 0).sum()) == 2 and int((depth[1] > 0).sum()) == 1


def test_voxelize_caps_keep_the_first_points_and_voxels_in_input_order():
    """The official hard-voxelisation caps on a 4 x 1 x 1 grid of 1 m cells, two frames (known answers)."""
    g = VolumeGrid([0, 0, 0, 4, 1, 1], [1, 1, 1])
    # x of each point (y = z = 0.5), feature = its input index; frame 0: cells 2, 0, 2, 2, 3, 0; frame 1: 1, 1
    xs = [2.5, 0.5, 2.2, 2.7, 3.5, 0.1, 1.5, 1.6]
    pts = torch.tensor([[x, 0.5, 0.5, float(i)] for i, x in enumerate(xs)])
    batch = torch.tensor([0, 0, 0, 0, 0, 0, 1, 1])
    full = voxelize(pts, batch, g, batch_size=2)
    assert full.coords[:, 3].tolist() == [0, 2, 3, 1]
    assert full.features[:, 3].tolist() == pytest.approx([3.0, 5.0 / 3.0, 4.0, 6.5])
    v = voxelize(pts, batch, g, batch_size=2, max_points=2)  # cell 2 keeps points 0 and 2, not 3
    assert v.coords[:, 3].tolist() == [0, 2, 3, 1]
    assert v.features[:, 3].tolist() == [3.0, 1.0, 4.0, 6.5] and v.features[1, 0].item() == pytest.approx(2.35)
    # frame 0 keeps the cells of its first two new points (2 from point 0, 0 from point 1) and drops cell 3;
    # frame 1 has its own budget
    v = voxelize(pts, batch, g, batch_size=2, max_points=2, max_voxels=2)
    assert v.coords.tolist() == [[0, 0, 0, 0], [0, 0, 0, 2], [1, 0, 0, 1]]
    assert v.features[:, 3].tolist() == [3.0, 1.0, 6.5]
    with pytest.raises(ValueError, match="max_voxels=0"):
        voxelize(pts, batch, g, batch_size=2, max_voxels=0)
