"""Trilinear lookup: known answers, zero padding, gradchecks, fast == reference in float64."""
import pytest
import torch

from unipad.geometry import VolumeGrid
from unipad.ops.trilinear import PaddedVolume, TrilinearLookup, trilinear, trilinear_reference

D = torch.float64
GRID = VolumeGrid([-4.0, -3.0, -2.0, 4.0, 3.0, 2.0], [1.0, 1.5, 2.0])  # X, Y, Z = 8, 4, 2


def _volume(b=2, c=3, seed=0, requires_grad=False):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(b, c, *GRID.shape_zyx, dtype=D, generator=g)
    return v.requires_grad_(requires_grad)


def _points(b=2, m=40, seed=1, margin=1.5, requires_grad=False):
    """Points over the box and up to ``margin`` metres beyond it (zero-padding region included)."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = GRID.lower.to(D) - margin, GRID.upper.to(D) + margin
    p = lo + (hi - lo) * torch.rand(b, m, 3, dtype=D, generator=g)
    return p.requires_grad_(requires_grad)


def _away_from_cell_faces(p: torch.Tensor, tol: float = 1e-3) -> torch.Tensor:
    """Nudge points off the voxel-centre planes, where trilinear interpolation has kinks."""
    u = GRID.to_index(p.detach())
    frac = u - u.floor()
    bad = (frac < tol) | (frac > 1 - tol)
    return torch.where(bad, p.detach() + 3 * tol * torch.tensor(GRID.voxel_size, dtype=D), p.detach())


@pytest.mark.parametrize("fn", [trilinear, trilinear_reference])
def test_values_at_voxel_centres(fn):
    vol = _volume()
    centres = GRID.voxel_centres(dtype=D).reshape(1, -1, 3).expand(2, -1, -1)  # [B, Z*Y*X, 3] in z, y, x order
    out = fn(vol, GRID, centres)
    expect = vol.flatten(2).transpose(1, 2)  # [B, Z*Y*X, C]
    torch.testing.assert_close(out, expect, rtol=0, atol=1e-12)


@pytest.mark.parametrize("fn", [trilinear, trilinear_reference])
def test_linear_field_reproduced_inside(fn):
    a = torch.tensor([[0.3, -1.2, 2.0], [1.0, 0.5, -0.25]], dtype=D)  # per channel gradient (per metre)
    c0 = torch.tensor([0.7, -0.1], dtype=D)
    centres = GRID.voxel_centres(dtype=D)  # [Z, Y, X, 3]
    vol = (centres @ a.t() + c0).permute(3, 0, 1, 2)[None]  # [1, 2, Z, Y, X]
    # points whose 8 corners are all inside: between the first and last voxel centres
    lo = GRID.lower.to(D) + 0.5 * torch.tensor(GRID.voxel_size, dtype=D)
    hi = GRID.upper.to(D) - 0.5 * torch.tensor(GRID.voxel_size, dtype=D)
    p = lo + (hi - lo) * torch.rand(1, 64, 3, dtype=D, generator=torch.Generator().manual_seed(3))
    out = fn(vol, GRID, p)
    torch.testing.assert_close(out, p @ a.t() + c0, rtol=0, atol=1e-12)
    if fn is trilinear:
        _, jac = trilinear(vol, GRID, p, with_jacobian=True)  # [B, M, C, 3] per metre
        torch.testing.assert_close(jac, a.expand(1, 64, 2, 3), rtol=0, atol=1e-12)


@pytest.mark.parametrize("fn", [trilinear, trilinear_reference])
def test_zero_padding(fn):
    vol = torch.ones(1, 1, *GRID.shape_zyx, dtype=D)
    x0, dx = GRID.pc_range[0], GRID.voxel_size[0]
    # along x at the centre of the (y, z) cell grid: inside -> 1; half a voxel beyond the last
    # centre -> fades linearly to 0 at one voxel beyond it; further out -> 0
    y = GRID.pc_range[1] + 1.5 * GRID.voxel_size[1]
    z = GRID.pc_range[2] + 0.5 * GRID.voxel_size[2]
    xs = torch.tensor([x0 + 0.5 * dx, x0 + 0.25 * dx, x0, x0 - 0.25 * dx, x0 - 0.5 * dx, x0 - 3 * dx], dtype=D)
    p = torch.stack([xs, torch.full_like(xs, y), torch.full_like(xs, z)], -1)[None]
    out = fn(vol, GRID, p)[0, :, 0]
    torch.testing.assert_close(out, torch.tensor([1.0, 0.75, 0.5, 0.25, 0.0, 0.0], dtype=D), rtol=0, atol=1e-12)


def test_reference_gradcheck_and_gradgradcheck():
    vol = _volume(b=1, c=2, requires_grad=True)
    p = _away_from_cell_faces(_points(b=1, m=6)).requires_grad_()
    fn = lambda v, q: trilinear_reference(v, GRID, q)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (vol, p))
    assert torch.autograd.gradgradcheck(fn, (vol, p))


def test_fast_gradcheck_values_and_jacobian():
    vol = _volume(b=2, c=2, requires_grad=True)
    p = _away_from_cell_faces(_points(b=2, m=5)).requires_grad_()
    assert torch.autograd.gradcheck(lambda v, q: trilinear(v, GRID, q), (vol, p))
    # the Jacobian output is differentiable too (w.r.t. volume and, through mixed terms, points)
    assert torch.autograd.gradcheck(lambda v, q: trilinear(v, GRID, q, with_jacobian=True)[1], (vol, p))


def test_fast_gradcheck_contraction():
    vol = _volume(b=1, c=3, requires_grad=True)
    p = _away_from_cell_faces(_points(b=1, m=5)).requires_grad_()
    g = torch.randn(1, 5, 3, dtype=D, requires_grad=True)

    def fn(v, q, gg):
        return TrilinearLookup(PaddedVolume(v, GRID), q).contract(gg, merge=False)

    assert torch.autograd.gradcheck(fn, (vol, p, g))


def test_fast_equals_reference_values_and_first_order():
    vol = _volume(requires_grad=True)
    p = _points(m=200, requires_grad=True)
    w = torch.randn(2, 200, 3, dtype=D)
    f_fast, f_ref = trilinear(vol, GRID, p), trilinear_reference(vol, GRID, p)
    torch.testing.assert_close(f_fast, f_ref, rtol=0, atol=1e-10)
    ga = torch.autograd.grad((f_fast * w).sum(), (vol, p))
    gb = torch.autograd.grad((f_ref * w).sum(), (vol, p))
    for a, b in zip(ga, gb):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_fast_jacobian_equals_reference_autograd():
    vol = _volume()
    p = _away_from_cell_faces(_points(m=30))
    _, jac = trilinear(vol, GRID, p, with_jacobian=True)  # [B, M, C, 3]
    full = torch.autograd.functional.jacobian(lambda q: trilinear_reference(vol, GRID, q).sum((0, 1)), p)  # [C,B,M,3]
    torch.testing.assert_close(jac, full.permute(1, 2, 0, 3), rtol=0, atol=1e-10)


@pytest.mark.parametrize("merge", [True, False])
def test_normal_contraction_second_order_matches_reference(merge):
    """n = J^T g(f) as the SDF field uses it, against autograd.grad(create_graph=True) of the reference."""
    torch.manual_seed(0)
    A = torch.randn(3, 3, dtype=D)  # g = tanh(f A): any smooth function of the looked-up values
    vol = _volume(requires_grad=True)
    p = _away_from_cell_faces(_points(m=50)).requires_grad_()
    w = torch.randn(2, 50, 3, dtype=D)

    look = TrilinearLookup(PaddedVolume(vol, GRID), p)
    f = look.values()
    g = torch.tanh(f @ A)
    n_fast = look.contract(g, merge=merge)
    loss_fast = (n_fast * w).sum() + (f**2).sum()

    q = p.detach().requires_grad_()
    f_ref = trilinear_reference(vol, GRID, q)
    g_ref = torch.tanh(f_ref @ A)
    # reference Jacobian d f_c / d x by autograd (create_graph: differentiable again), then J^T g
    jac = torch.stack([torch.autograd.grad(f_ref[..., c].sum(), q, create_graph=True)[0] for c in range(3)], -2)
    n_ref = (jac * g_ref[..., None]).sum(-2)
    loss_ref = (n_ref * w).sum() + (f_ref**2).sum()
    torch.testing.assert_close(n_fast, n_ref, rtol=0, atol=1e-10)
    ga = torch.autograd.grad(loss_fast, (vol, p))
    gb = torch.autograd.grad(loss_ref, (vol, q))
    for a, b in zip(ga, gb):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_batches_use_their_own_volume():
    vol = _volume(b=2)
    p = _points(b=1, m=20).expand(2, -1, -1)
    out = trilinear(vol, GRID, p)
    torch.testing.assert_close(out[1], trilinear(vol[1:], GRID, p[1:])[0])
    assert not torch.allclose(out[0], out[1])


def test_float32_fast_close_to_reference():
    vol = _volume().float()
    p = _points(m=500).float()
    torch.testing.assert_close(trilinear(vol, GRID, p), trilinear_reference(vol, GRID, p), rtol=1e-5, atol=1e-5)


def test_bad_inputs_raise():
    vol = _volume()
    with pytest.raises(ValueError, match="points"):
        trilinear(vol, GRID, torch.zeros(2, 5, 2, dtype=D))
    with pytest.raises(ValueError, match="features"):
        trilinear(vol[:, :, :1], GRID, torch.zeros(2, 5, 3, dtype=D))
    with pytest.raises(ValueError, match="points"):
        trilinear_reference(vol, GRID, torch.zeros(3, 5, 3, dtype=D))


def test_merged_contraction_needs_its_own_values_call():
    """contract(merge=True) takes the slot of the last values() call: none before it, or a second merge, is refused."""
    vol = _volume(b=1, c=3, requires_grad=True)
    look = TrilinearLookup(PaddedVolume(vol, GRID), _points(b=1, m=4))
    g = torch.randn(1, 4, 3, dtype=D)
    with pytest.raises(ValueError, match=r"contract\(merge=True\): expected one values\(\) call before it"):
        look.contract(g)
    look.values()
    look.contract(g)
    with pytest.raises(ValueError, match="each slot serves one contraction"):
        look.contract(g)
    look.contract(g, merge=False)  # an independent contraction needs no slot
