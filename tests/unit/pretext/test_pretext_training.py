"""Each competing pre-training objective: two training steps of the preset=test model (finite terms, the encoder
gets gradients, finite validation metrics, an export the fine-tune hand-off loads), a tiny overfit of its decoder
on a fixed volume, and the default objective still rendering."""
import copy

import pytest
import torch
from hydra.utils import instantiate

from tests.conftest import compose_config
from tests.unit.rays.scene import make_batch
from unipad.artifacts.export import export_pretrained
from unipad.geometry import VolumeGrid
from unipad.pretext.base import PretextInput
from unipad.pretext.depth import ImageDepthPretext
from unipad.pretext.mae import MaskedPointPretext
from unipad.pretext.occupancy import OccupancyPretext
from unipad.tasks.handoff import load_handoff
from unipad.types import BranchOutput, VoxelVolume

pytestmark = pytest.mark.usefixtures("one_thread")

CAMERA = ["modality=camera", "encoder=convnext_pico"]
GRID = VolumeGrid([-16, -16, -3, 16, 16, 3], [2, 2, 1.5])  # the preset=test grid


def test_the_default_objective_is_rendering(tmp_path):
    cfg = compose_config(["preset=test"], run_dir=tmp_path)
    assert cfg.task.pretext is None and cfg.task.renderer is not None and cfg.callbacks.render_maps is not None
    assert cfg.mask is not None and cfg.optimized_metric == "val/loss_depth"


@pytest.mark.parametrize("pretext, overrides, encoder, metric", [
    ("occupancy", [], "lidar_encoder", "occupancy_acc"),
    ("mae", [], "lidar_encoder", "chamfer_m"),
    ("depth", CAMERA, "camera_encoder", "depth_abs_rel"),
])
def test_two_steps_train_the_encoder_and_the_export_hands_off(tmp_path, pretext, overrides, encoder, metric):
    cfg = compose_config(["preset=test", f"pretext={pretext}", *overrides], run_dir=tmp_path)
    assert cfg.callbacks.render_maps is None
    torch.manual_seed(0)
    task = instantiate(cfg.task, run_config=None)
    assert task.renderer is None and task.rays is None
    batch = make_batch()  # LiDAR points on a wall 10 m ahead, two cameras
    parts = task.export_modules()
    before = copy.deepcopy(parts[encoder].state_dict())
    opt = torch.optim.Adam(task.parameters(), lr=1e-3)
    for step in range(2):
        total, terms, _ = task.shared_step(batch, "train", step)
        assert torch.isfinite(total) and set(terms) == set(task.pretext.loss_weights)
        opt.zero_grad()
        total.backward()
        opt.step()
    after = parts[encoder].state_dict()
    assert any(not torch.equal(v, after[k]) for k, v in before.items())  # the objective trained the encoder
    task.eval()
    with torch.no_grad():
        _, _, sums = task.shared_step(batch, "val", 0)
    value = task.pretext.metrics(sums)[metric]
    assert torch.isfinite(value) and value >= 0

    # the export: the encoder-side parts and the pretext's decoder (no renderer); the hand-off loads the encoder
    assert "pretext" in parts and "renderer" not in parts
    path = export_pretrained(tmp_path / "pretrained.pt", parts, None)
    fresh = {k: copy.deepcopy(m) for k, m in task.volume_parts().items()}
    for p in fresh[encoder].parameters():
        p.data.zero_()
    load_handoff(str(path), fresh, ["encoder"])
    assert all(torch.equal(v, after[k]) for k, v in fresh[encoder].state_dict().items())


def _fixed_inputs(with_mask=False):
    """A fixed random volume on the test grid over the wall scene (masked: the voxels holding the wall)."""
    batch = make_batch()
    g = torch.Generator().manual_seed(0)
    vol = VoxelVolume(torch.randn(1, 8, *GRID.shape_zyx, generator=g), GRID)
    masked = None
    if with_mask:
        zyx, inside = GRID.voxel_coords(batch.points[:, :3])
        masked = torch.zeros(1, *GRID.shape_zyx, dtype=torch.bool)
        masked[0, zyx[inside, 0], zyx[inside, 1], zyx[inside, 2]] = True
    levels = [torch.randn(2, 8, 32 // s, 32 // s, generator=g) for s in (4, 8)]  # 24 x 32 images padded to 32
    return PretextInput(vol, batch, [BranchOutput(vol, masked)], levels, (32, 32), GRID)


@pytest.mark.parametrize("make, with_mask", [
    (lambda: OccupancyPretext(8, width=32, queries_per_frame=96), False),
    (lambda: MaskedPointPretext(8, width=32, points_per_voxel=4, max_target_points=8), True),
    (lambda: ImageDepthPretext(8, width=16, init_depth=4.0), False),
])
def test_the_decoder_overfits_a_fixed_volume(make, with_mask):
    torch.manual_seed(0)
    pretext, inputs = make(), _fixed_inputs(with_mask)
    opt = torch.optim.Adam(pretext.parameters(), lr=1e-2)
    losses = []
    for _ in range(30):
        total = pretext.total(pretext(inputs, torch.Generator().manual_seed(0)).terms)  # the same draws each step
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.5 * losses[0], losses


def test_mae_needs_the_lidar_mask():
    with pytest.raises(ValueError, match="pretext=mae: no branch masks its input"):
        MaskedPointPretext(8)(_fixed_inputs(with_mask=False), torch.Generator())


def test_unknown_loss_weight_is_refused():
    with pytest.raises(ValueError, match=r"pretext.loss_weights: unknown term\(s\) \['rgb'\]"):
        OccupancyPretext(8, loss_weights={"occupancy": 1.0, "rgb": 1.0})


def test_the_depth_pretext_skips_the_lift_and_matches_the_full_path(tmp_path):
    """pretext=depth reads only the FPN levels: its step runs no view transform or projection, and its loss equals
    the one of the full path (lift + projection built, then ignored)."""
    cfg = compose_config(["preset=test", "pretext=depth", *CAMERA], run_dir=tmp_path)
    torch.manual_seed(0)
    task = instantiate(cfg.task, run_config=None)
    calls = []
    for part in (task.branches["camera"].view_transform, task.projection):
        part.register_forward_hook(lambda *_: calls.append(1))
    batch = make_batch()
    fast, terms, _ = task.shared_step(batch, "train", 0)
    assert not calls and set(terms) == {"depth"}
    task.pretext.needs_volume = True  # the full path, on this instance only
    full, _, _ = task.shared_step(batch, "train", 0)
    assert calls and torch.equal(fast, full)
