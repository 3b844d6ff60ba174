import torch

from unipad.losses.render import depth_metrics, render_losses, rgb_metrics
from unipad.types import RayBundle, RenderOutput


def _rays():
    depth = torch.tensor([[10.0, 20.0, 5.0, 8.0]])
    return RayBundle(
        origins=torch.zeros(1, 4, 3),
        directions=torch.tensor([[1.0, 0, 0]]).expand(1, 4, 3),
        depth=depth,
        has_depth=torch.tensor([[True, True, False, True]]),
        valid=torch.tensor([[True, True, True, False]]),
        rgb=torch.full((1, 4, 3), 0.5),
    )


def _out(depth, rgb=None):
    return RenderOutput(depth=depth, weights=torch.zeros(1, 4, 2), accumulation=torch.zeros(1, 4), t_mid=torch.zeros(1, 4, 2), rgb=rgb)


def test_depth_l1_only_on_rays_with_depth_in_scaled_units():
    out = _out(torch.tensor([[12.0, 17.0, 100.0, 100.0]]), rgb=torch.full((1, 4, 3), 0.75))
    losses = render_losses(out, _rays(), scene_scale=0.5)
    # rays 0 and 1 supervise depth (2 has no depth, 3 is padding): mean(|2|, |3|) * 0.5
    assert torch.isclose(losses["depth"], torch.tensor(1.25))
    # colour over the 3 valid rays
    assert torch.isclose(losses["rgb"], torch.tensor(0.25))


def test_no_supervised_ray_gives_zero_with_graph():
    rays = _rays()
    rays.has_depth[:] = False
    d = torch.tensor([[1.0, 2, 3, 4]], requires_grad=True)
    loss = render_losses(_out(d), rays, 1.0)["depth"]
    loss.backward()
    assert loss.item() == 0 and d.grad is not None


def test_depth_metrics_sums_by_region():
    out = _out(torch.tensor([[12.0, 17.0, 100.0, 100.0]]))
    m = depth_metrics(out, _rays(), region=torch.tensor([[True, False, True, True]]))
    assert m["count"] == 1 and torch.isclose(m["l1_sum"], torch.tensor(2.0))
    assert torch.isclose(m["absrel_sum"], torch.tensor(0.2))


def test_rgb_metrics_squared_error_over_valid_rays():
    rgb = torch.full((1, 4, 3), 0.5)
    rgb[0, 0] = 0.6  # error 0.1 on every channel of ray 0; ray 3 (padding) is ignored whatever it renders
    rgb[0, 3] = 0.0
    m = rgb_metrics(_out(torch.zeros(1, 4), rgb=rgb), _rays())
    assert torch.isclose(m["rgb_se_sum"], torch.tensor(0.03)) and m["rgb_count"] == 9
    mse = m["rgb_se_sum"] / m["rgb_count"]
    assert torch.isclose(-10 * torch.log10(mse), torch.tensor(10 * 2.0 + 10 * torch.log10(torch.tensor(3.0)).item()))
    assert rgb_metrics(_out(torch.zeros(1, 4)), _rays()) == {}
