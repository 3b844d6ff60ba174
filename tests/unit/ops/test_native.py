"""Compiled trilinear kernels: equal to plain torch on tiny tensors, atomic build, clean fallback."""
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from tests.conftest import ROOT, torch_threads
from unipad.fields.sdf_field import SDFField
from unipad.geometry import VolumeGrid
from unipad.ops import native
from unipad.types import VoxelVolume

pytestmark = pytest.mark.skipif(not native.available(), reason="no C compiler: kernels not built")


def _case(n=300, rows=50, c=32, g=1, dtype=torch.float64, seed=0):
    gen = torch.Generator().manual_seed(seed)
    table = torch.randn(rows, c, dtype=dtype, generator=gen)
    idx = torch.randint(0, rows, (n, 8), generator=gen)  # duplicates within and across points
    w = torch.randn(n, g, 8, dtype=dtype, generator=gen)
    return table, idx, w


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c,g", [(32, 1), (5, 3), (300, 2)])
@pytest.mark.parametrize("threads", [1, 2])
def test_blend_equals_weighted_gather(dtype, c, g, threads):
    table, idx, w = _case(c=c, g=g, dtype=dtype)
    with torch_threads(threads):
        out = native.blend(table, idx, w)
    expect = (table[idx][:, None] * w[..., None]).sum(2)  # [N, G, 8, C] -> [N, G, C]
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out, expect, rtol=tol, atol=tol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("c,n_src", [(32, 1), (32, 4), (7, 2), (300, 3)])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("runs", [False, True])
def test_splat_equals_index_add(dtype, c, n_src, threads, runs):
    rows, n = 40, 500
    gen = torch.Generator().manual_seed(1)
    idx = torch.randint(0, rows, (n, 8), generator=gen)
    if runs:  # sorted points, as the lookup passes them: runs of equal corner rows
        idx = idx[:25][torch.randint(0, 25, (n,), generator=gen).sort().values]
    sources = [(torch.randn(n, c, dtype=dtype, generator=gen), torch.randn(n, 8, dtype=dtype, generator=gen))
               for _ in range(n_src)]
    with torch_threads(threads):
        out = native.splat(rows, idx, sources)
    expect = torch.zeros(rows, c, dtype=dtype)
    for v, w in sources:
        expect.index_add_(0, idx.reshape(-1), (w[:, :, None] * v[:, None, :]).reshape(-1, c))
    tol = 1e-11 if dtype == torch.float64 else 1e-4
    torch.testing.assert_close(out, expect, rtol=tol, atol=tol)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("threads", [1, 2])
def test_corner_weights_known_answer_and_equal_to_torch(dtype, threads, monkeypatch):
    gen = torch.Generator().manual_seed(2)
    n = 333
    ax, dax = torch.rand(n, 3, 2, dtype=dtype, generator=gen), torch.randn(n, 3, 2, dtype=dtype, generator=gen)
    sel = (0, 1, 2, 4, 3, 5, 6, 7)
    with torch_threads(threads):
        out = native.corner_weights(ax, dax, sel)
    # known answer: corner k = 4 dz + 2 dy + dx of set g is prod_a (dax if bit a of sel[g] else ax)[a, d_a]
    for g, s in enumerate(sel):
        for k in range(8):
            d = (k & 1, k >> 1 & 1, k >> 2 & 1)
            f = [(dax if s >> a & 1 else ax)[:, a, d[a]] for a in range(3)]
            torch.testing.assert_close(out[:, g, k], (f[2] * f[1]) * f[0], rtol=0, atol=0)
    # the lookup's torch fallback gives the same bits
    from unipad.ops.trilinear import Corners

    corners = Corners.__new__(Corners)
    corners.ax, corners.dax = ax, dax
    monkeypatch.setattr(native, "usable", lambda *t: False)
    torch.testing.assert_close(corners.weights(sel), out, rtol=0, atol=0)


def _field_grads(use_native: bool, monkeypatch, need_rgb: bool):
    """Outputs and all gradients of the fast SDF field with the compiled kernels on or off."""
    if not use_native:
        monkeypatch.setattr(native, "usable", lambda *t: False)
    torch.manual_seed(0)
    grid = VolumeGrid([-4.0, -4.0, -2.0, 4.0, 4.0, 2.0], [1.0, 1.0, 1.0])
    field = SDFField(in_channels=6, sdf_layers=3, sdf_width=8, geo_feat_dim=4, rgb_layers=2, rgb_width=8).double()
    feats = torch.randn(1, 6, *grid.shape_zyx, dtype=torch.float64, requires_grad=True)
    pts = (torch.rand(1, 20, 7, 3, dtype=torch.float64) - 0.5) * torch.tensor([9.0, 9.0, 5.0], dtype=torch.float64)
    dirs = F.normalize(torch.randn(1, 20, 3, dtype=torch.float64), dim=-1)
    out = field(VoxelVolume(feats, grid), pts, dirs, need_gradients=True, need_rgb=need_rgb)
    loss = out.sdf.sum() + out.gradients.pow(2).sum() + (out.rgb.sum() if need_rgb else 0)
    loss.backward()
    monkeypatch.undo()
    return [out.sdf, out.gradients, feats.grad, *[p.grad for p in field.parameters() if p.grad is not None]]


@pytest.mark.parametrize("need_rgb", [False, True])
def test_sdf_field_same_with_and_without_compiled_kernels(monkeypatch, need_rgb):
    a = _field_grads(True, monkeypatch, need_rgb)
    b = _field_grads(False, monkeypatch, need_rgb)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-12)


def _run_python(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**os.environ, **env}, check=False)


def test_build_lands_in_the_cache_atomically(tmp_path):
    code = "from unipad.ops import native; print(native.available())"
    out = _run_python(code, UNIPAD_CACHE_DIR=str(tmp_path))
    assert out.returncode == 0 and out.stdout.strip() == "True", out.stderr
    files = sorted(p.name for p in (tmp_path / "kernels").iterdir())
    assert len(files) == 1 and files[0].startswith("trilinear_kernels-") and files[0].endswith(".so"), files


def test_failed_build_warns_and_falls_back_to_torch_kernels(tmp_path):
    code = (
        "import torch; from unipad.ops import native; from unipad.ops.trilinear import trilinear, "
        "trilinear_reference; from unipad.geometry import VolumeGrid\n"
        "g = VolumeGrid([-2., -2., -1., 2., 2., 1.], [1., 1., 1.])\n"
        "v = torch.randn(1, 3, *g.shape_zyx, dtype=torch.float64); p = torch.rand(1, 30, 3, dtype=torch.float64) * 3 - 1.5\n"
        "assert not native.available()\n"
        "torch.testing.assert_close(trilinear(v, g, p), trilinear_reference(v, g, p)); print('fallback ok')"
    )
    out = _run_python(code, UNIPAD_CACHE_DIR=str(tmp_path), CC="/bin/false")
    assert out.returncode == 0, out.stderr
    assert "fallback ok" in out.stdout
    assert "compiled trilinear kernels (the torch kernels instead) unavailable" in out.stderr and "/bin/false" in out.stderr
    assert not list((tmp_path / "kernels").glob("*.so*"))  # nothing half-written left behind


def test_disabled_by_environment(tmp_path):
    out = _run_python("from unipad.ops import native; print(native.available())",
                      UNIPAD_NATIVE="0", UNIPAD_CACHE_DIR=str(tmp_path))
    assert out.stdout.strip() == "False" and not (tmp_path / "kernels").exists()
