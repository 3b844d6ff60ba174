"""The SDF field's MLP head backends: compiled C kernel, blocked torch Function, torch.compile; all equal."""
import os
import subprocess
import sys

import pytest
import torch

from tests.conftest import ROOT, torch_threads
from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.ops import field_mlp, fused_mlp
from unipad.types import VoxelVolume

needs_kernel = pytest.mark.skipif(not field_mlp.available(), reason="no C compiler: field MLP kernel not built")
GRID = VolumeGrid([-8.0, -8.0, -2.0, 8.0, 8.0, 2.0], [1.0, 1.0, 1.0])


@pytest.fixture
def backend():
    old = fused_mlp.get_backend()
    yield fused_mlp.set_backend
    fused_mlp.set_backend(old)


def _field_run(backend_name, lookup, rows, need_gradients, need_rgb, layers=(4, 3), device="cpu", seed=0):
    """Outputs, volume gradient and every parameter gradient of one field call + a loss using all outputs."""
    fused_mlp.set_backend(backend_name)
    gen = torch.Generator().manual_seed(seed)
    feat = (0.5 * torch.randn(1, 8, *GRID.shape_zyx, dtype=torch.float64, generator=gen)).to(device)
    feat.requires_grad_()
    ext = torch.tensor([18.0, 18.0, 5.0], dtype=torch.float64)  # some points outside the grid
    pts = ((torch.rand(1, rows, 1, 3, dtype=torch.float64, generator=gen) - 0.5) * ext).to(device)
    dirs = torch.nn.functional.normalize(torch.randn(1, rows, 3, dtype=torch.float64, generator=gen), dim=-1)
    torch.manual_seed(seed + 1)
    field = SDFField(in_channels=8, sdf_layers=layers[0], sdf_width=16, geo_feat_dim=5, rgb_layers=layers[1],
                     rgb_width=8, softplus_beta=10.0, lookup=lookup).double().to(device)
    out = field(VoxelVolume(feat, GRID), pts, dirs.to(device), need_gradients=need_gradients, need_rgb=need_rgb)
    w = torch.randn(out.sdf.shape, dtype=torch.float64, generator=gen).to(device)
    loss = (out.sdf * w).sum()
    if out.gradients is not None:
        loss = loss + (out.gradients.norm(dim=-1) - 1).square().sum()  # eikonal-like: second-order terms
    if out.rgb is not None:
        loss = loss + (out.rgb * torch.linspace(0.5, 1.5, 3, dtype=torch.float64, device=device)).square().sum()
    loss.backward()
    res = [out.sdf, feat.grad] + [t for t in (out.gradients, out.rgb) if t is not None]
    return [t.detach().cpu() for t in res + [p.grad for p in field.parameters() if p.grad is not None]]


def _assert_same(a, b, tol=1e-10):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        err = float((x - y).abs().max() / y.abs().max().clamp_min(1e-30))
        assert err <= tol, err


@needs_kernel
@pytest.mark.parametrize("rows", [1, 63, 64, 65, 203])  # block of 64 rows: tails, exact and several blocks
@pytest.mark.parametrize("need_gradients,need_rgb", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("threads", [1, 2])
def test_c_kernel_equals_torch_path_float64(backend, rows, need_gradients, need_rgb, threads):
    with torch_threads(threads):
        c = _field_run("c", "fast", rows, need_gradients, need_rgb)
        t = _field_run("torch", "fast", rows, need_gradients, need_rgb)
    _assert_same(c, t)


@needs_kernel
@pytest.mark.parametrize("layers", [(2, 1), (6, 4)])
def test_c_kernel_equals_reference_other_depths(backend, layers):
    c = _field_run("c", "fast", 97, True, True, layers)
    r = _field_run("torch", "reference", 97, True, True, layers)
    _assert_same(c, r)


@needs_kernel
def test_backend_resolution(backend):
    backend("auto")
    assert fused_mlp.resolve_backend(torch.zeros(2, 3), 5) == "c"
    assert fused_mlp.resolve_backend(torch.zeros(2, 3), 0) == "torch"  # no hidden layer: torch path
    assert fused_mlp.resolve_backend(torch.zeros(2, 3, dtype=torch.float16), 5) == "torch"
    backend("torch")
    assert fused_mlp.resolve_backend(torch.zeros(2, 3), 5) == "torch"


def test_unavailable_kernel_falls_back_with_same_values(backend, monkeypatch):
    ref = _field_run("torch", "fast", 70, True, True)
    monkeypatch.setattr(field_mlp._LIB, "tried", True)
    monkeypatch.setattr(field_mlp._LIB, "lib", None)
    assert not field_mlp.available()
    assert fused_mlp.resolve_backend(torch.zeros(2, 3), 5) == "torch"
    _assert_same(_field_run("auto", "fast", 70, True, True), ref, tol=0.0)


def test_failed_build_warns_once_and_renders(tmp_path):
    code = (
        "import torch; from unipad.ops import field_mlp, fused_mlp; from unipad.fields.sdf_field import SDFField\n"
        "from unipad.geometry import VolumeGrid; from unipad.types import VoxelVolume\n"
        "g = VolumeGrid([-2., -2., -1., 2., 2., 1.], [1., 1., 1.])\n"
        "v = VoxelVolume(torch.randn(1, 4, *g.shape_zyx), g)\n"
        "o = SDFField(in_channels=4)(v, torch.rand(1, 5, 2, 3), torch.randn(1, 5, 3), need_rgb=True)\n"
        "assert not field_mlp.available() and o.rgb.shape == (1, 5, 2, 3); print('fallback ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "UNIPAD_CACHE_DIR": str(tmp_path), "CC": "/bin/false"}, check=False)
    assert out.returncode == 0, out.stderr
    assert "fallback ok" in out.stdout
    assert out.stderr.count("compiled field MLP kernel (the torch kernels instead) unavailable") == 1


def test_unknown_backend_rejected():
    with pytest.raises(ValueError, match="expected one of"):
        fused_mlp.set_backend("triton")


def test_field_head_equals_fused_function(backend):
    # the differentiable form behind the "compile" backend, run eagerly (torch.compile is tested on CUDA)
    backend("torch")
    ref = _field_run("torch", "fast", 50, True, True)
    monkey = fused_mlp._compiled
    monkey["fn"] = fused_mlp.field_head
    try:
        got = _field_run("compile", "fast", 50, True, True)
    finally:
        monkey.pop("fn")
    _assert_same(got, ref)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_compiled_head_on_cuda_equals_reference(backend):
    got = _field_run("compile", "fast", 300, True, True, device="cuda")
    ref = _field_run("torch", "reference", 300, True, True, device="cuda")
    _assert_same(got, ref)
