"""The SDF field's fused kernel: both injection MLPs and the analytic normal in one autograd Function.

:func:`composed_weights` folds every feature injection of an MLP into the layer that consumes it
(one matmul for all injections); :class:`FusedFieldFn` runs the SDF MLP, its analytic normal and
the RGB MLP on looked-up features with a hand-written backward that includes the second-order
terms (training never runs a double backward). Used by :class:`unipad.fields.sdf_field.SDFField`
(``lookup="fast"``). Reference: :func:`field_head` and the field's ``lookup="reference"`` path
(tests/unit/ops/test_field_mlp.py, tests/unit/fields/test_sdf_field.py).
Backends (:func:`set_backend`, or ``$UNIPAD_FIELD_MLP``), same values up to rounding:

* ``"c"``: the compiled C kernel of :mod:`unipad.ops.field_mlp` (CPU; the default there where it
  builds): the whole head per block of 64 rows in cache, forward recomputed in the backward.
* ``"torch"``: FusedFieldFn's blocked torch code, rows in blocks of ``CHUNK_ROWS`` with preallocated
  scratch (the CPU fallback; the default on other devices).
* ``"compile"``: :func:`field_head` (the same forward as plain differentiable torch ops, autograd for
  the backward, the Jacobian's volume gradient through the lookup) under ``torch.compile``; the path
  for GPUs (Triton) and the alternative measured on CPU (docs/benchmarks.md, "Render head").
* ``"auto"`` (default): ``"c"`` on CPU where the kernel is available, else ``"torch"``.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from unipad.ops import field_mlp
from unipad.ops.trilinear import Corners

__all__ = [
    "BACKENDS",
    "CHUNK_ROWS",
    "FusedConfig",
    "FusedFieldFn",
    "compiled_head",
    "composed_weights",
    "field_head",
    "get_backend",
    "resolve_backend",
    "set_backend",
]

BACKENDS = ("auto", "c", "torch", "compile")
_backend = {"name": os.environ.get("UNIPAD_FIELD_MLP", "auto")}

CHUNK_ROWS = 16384  # rows per block of the fused MLP kernel: each block's temporaries stay in cache
SOFTPLUS_THRESHOLD = 20.0  # nn.Softplus default: linear above beta * z > 20


def composed_weights(fc_p: nn.Linear, fc_c: nn.ModuleList, lins: nn.ModuleList, keep_out: int | None):
    """Composed form of an injection MLP: (M [Q, in], b [Q], P [W0, 3], hidden list).

    Layer l computes lin_l(h + fc_c[l](c)) (+ fc_p(x) at l = 0), i.e. z_l = (W_l A_l) c + W_l h
    + (W_l a_l + b_l); ``keep_out`` keeps only the first rows of the output layer.
    """
    n = len(lins)
    Ms, bs, H = [], [], []
    for l in range(n):
        wl, bl = lins[l].weight, lins[l].bias
        if l == n - 1 and keep_out is not None:
            wl, bl = wl[:keep_out], bl[:keep_out]
        bias_in = fc_c[l].bias if l > 0 else fc_c[l].bias + fc_p.bias
        Ms.append(wl @ fc_c[l].weight)
        bs.append(torch.addmv(bl, wl, bias_in))
        if l == 0:
            P = wl @ fc_p.weight
        else:
            H.append(wl)
    return torch.cat(Ms, 0), torch.cat(bs, 0), P, H


class FusedConfig(NamedTuple):
    """Sizes and switches of one fused call (hashable, passed through the autograd Function)."""

    sdf_width: int
    sdf_out: int  # 1 + geo (or 1 when colour is not needed)
    n_sdf: int  # number of SDF hidden weight matrices (= sdf_layers - 1)
    beta: float
    normals: bool
    rgb: bool
    rgb_width: int
    n_rgb: int  # number of RGB hidden weight matrices (= rgb_layers - 1)
    scale: float  # scene_scale: d/dx_n = (1 / scale) d/dx_metric


def set_backend(name: str) -> None:
    """Select the head's backend (one of BACKENDS) for later calls, process-wide."""
    if name not in BACKENDS:
        raise ValueError(f"field MLP backend {name!r}: expected one of {BACKENDS}")
    _backend["name"] = name


def get_backend() -> str:
    return _backend["name"]


def resolve_backend(f: torch.Tensor, n_sdf: int) -> str:
    """The backend a call on ``f`` uses: "c", "torch" or "compile" ("c" needs n_sdf >= 1)."""
    name = _backend["name"]
    if name not in BACKENDS:
        raise ValueError(f"$UNIPAD_FIELD_MLP={name!r}: expected one of {BACKENDS}")
    if name == "compile":
        return name
    if name in ("auto", "c") and n_sdf >= 1 and field_mlp.usable(f):
        return "c"
    return "torch"


def field_head(cfg: FusedConfig, f, x, jac, dirs, *params):
    """FusedFieldFn's forward as plain differentiable torch ops (for ``torch.compile`` and GPUs).

    f [N, C], x [N, 3], jac [N, 3, C] (d f / d x metric; None without normals), dirs [N, 3] (rgb)
    -> (sdf [N], normal [N, 3] if normals, rgb [N, 3] if rgb). Autograd gives the second-order terms.
    """
    W, O, nh, beta, normals, rgb_on, Wr, nr, scale = cfg
    M, b, P = params[:3]
    H = params[3 : 3 + nh]
    sb = _blocks(nh, W, O)
    q = torch.addmm(b, f, M.t())
    z = q[:, sb[0]] + x @ P.t()
    slopes = []
    for l in range(nh):
        slopes.append(torch.where(z * beta > SOFTPLUS_THRESHOLD, 1.0, torch.sigmoid(z * beta)))
        z = q[:, sb[l + 1]] + F.softplus(z, beta=beta) @ H[l].t()
    outputs = [z[:, 0]]
    if not normals:
        return tuple(outputs)
    if nh == 0:
        g, m = M[0].expand_as(f), P[0].expand_as(x)
    else:
        d = slopes[-1] * H[-1][0]
        g = M[sb[-1].start] + d @ M[sb[nh - 1]]
        for l in range(nh - 1, 0, -1):
            d = slopes[l - 1] * (d @ H[l - 1])
            g = g + d @ M[sb[l - 1]]
        m = d @ P
    normal = torch.einsum("nac,nc->na", jac, g) / scale + m
    outputs.append(normal)
    if rgb_on:
        Mf, Mu, c, Pr = params[3 + nh : 7 + nh]
        Hr = params[7 + nh :]
        rb = _blocks(nr, Wr, 3)
        u = torch.cat([dirs, normal, z[:, 1:]], 1)
        a = torch.addmm(c, f, Mf.t()) + u @ Mu.t()
        z = a[:, rb[0]] + x @ Pr.t()
        for l in range(nr):
            z = a[:, rb[l + 1]] + torch.relu(z) @ Hr[l].t()
        outputs.append(torch.sigmoid(z))
    return tuple(outputs)


_compiled: dict = {}


def compiled_head():
    """``torch.compile(field_head, dynamic=True)`` (built once per process)."""
    if "fn" not in _compiled:
        _compiled["fn"] = torch.compile(field_head, dynamic=True)
    return _compiled["fn"]


def _block_rows(f: torch.Tensor) -> int:
    """Rows per block: CHUNK_ROWS on CPU (cache-sized); everything at once on accelerators."""
    n = max(f.shape[0], 1)
    return n if f.device.type != "cpu" else min(CHUNK_ROWS, n)


def _blocks(n_hidden: int, width: int, out_dim: int) -> list[slice]:
    b = [slice(l * width, (l + 1) * width) for l in range(n_hidden)]
    b.append(slice(n_hidden * width, n_hidden * width + out_dim))
    return b


def _softplus_with_slope(z: torch.Tensor, beta: float, h: torch.Tensor, s: torch.Tensor, tmp: torch.Tensor) -> None:
    """h = softplus_beta(z), s = its slope sigmoid(beta z), into preallocated h, s (tmp: scratch).

    softplus_beta(z) = relu(z) - log(sigmoid(beta |z|)) / beta and sigmoid(beta |z|) = max(s, 1 - s):
    one sigmoid and one log (softplus alone costs an exp and a log1p), no denormals from the exp
    of large negative arguments. Like ``nn.Softplus`` (threshold 20) the function is exactly linear
    where beta z > 20, so both paths compute the same function.
    """
    torch.mul(z, beta, out=s)
    # in float32 sigmoid(x) rounds to exactly 1 for x > 17, so the threshold needs no masking there
    linear = s > SOFTPLUS_THRESHOLD if s.dtype == torch.float64 else None
    s.sigmoid_()
    torch.sub(s, 0.5, out=tmp)
    tmp.abs_().add_(0.5).log_()
    if linear is not None:
        tmp.masked_fill_(linear, 0.0)
        s.masked_fill_(linear, 1.0)
    torch.clamp(z, min=0.0, out=h)
    h.add_(tmp, alpha=-1.0 / beta)


class FusedFieldFn(torch.autograd.Function):
    """SDF MLP (+ analytic normal) (+ RGB MLP) on looked-up features, hand-written backward.

    SDF, per point as row vectors: q = f M^T + b; z_0 = q_0 + x P^T; h_l = softplus(z_{l-1});
    z_l = q_l + h_l H_l^T; [sdf, geo] = z_{L-1}.
    Normal: adjoint d_{L-2} = s_{L-1} * H_{L-1}[0], d_{l-1} = s_l * (d_l H_l) with s = softplus';
    g = d sdf / d f = sum_l d_l M_l + M_{L-1}[0]; n = d_0 P + (J^T g) / scale, J = d f / d x (metric).
    RGB: u = [dir, n, geo]; a = f Mf^T + u Mu^T + c; a_0 += x Pr^T; a_l += relu(a_{l-1}) Hr_l^T;
    rgb = sigmoid(a_last).
    Backward: RGB, then the normal (second-order terms with softplus'' = beta s (1 - s)), then the
    SDF. The normal's volume gradient (d n / d table through J, as a splat source (g, u) with
    u = sum_a gn_a dw_a / scale) is returned as the gradient of the lookup's splat slot, so the
    lookup's backward splats it together with the values' gradient.

    ``apply(cfg, corners, table, f, slot_values, slot_weights, x, dirs, *params)``: table is the
    lookup's padded volume (for the Jacobian), f [N, C] its values and (slot_values, slot_weights)
    its :class:`unipad.ops.trilinear.SplatSlot` (``ValuesFn.apply(..., with_slot=True)``), or
    ``None, None`` when no volume gradient is wanted.
    """

    @staticmethod
    def forward(ctx, cfg: FusedConfig, corners: Corners, table, f, slot_values, slot_weights, x, dirs, *params):
        ctx.native = resolve_backend(f, cfg.n_sdf) == "c"
        if ctx.native:
            return _native_forward(ctx, cfg, corners, table, f, x, dirs, params)
        W, O, nh, beta, normals, rgb_on, Wr, nr, scale = cfg
        M, b, P = params[:3]
        H = params[3 : 3 + nh]
        n, C = f.shape
        sb = _blocks(nh, W, O)
        out = f.new_empty(n, O)
        hs, ss = f.new_empty(nh, n, W), f.new_empty(nh, n, W)
        ds = f.new_empty(n, nh * W) if normals and nh else None
        g = f.new_empty(n, C) if normals else None
        normal = f.new_empty(n, 3) if normals else None
        jac = [] if normals else None  # per-block Jacobians [k, 3, C] (kept for backward)
        dws = [] if normals else None  # per-block corner-weight derivatives [k, 3, 8]
        if rgb_on:
            Mf, Mu, c, Pr = params[3 + nh : 7 + nh]
            Hr = params[7 + nh :]
            rb = _blocks(nr, Wr, 3)
            hr = f.new_empty(nr, n, Wr)
            rgb = f.new_empty(n, 3)
            ubuf = f.new_empty(_block_rows(f), Mu.shape[1])
            abuf = f.new_empty(_block_rows(f), Mf.shape[0])
        ch = _block_rows(f)
        qbuf, tbuf = f.new_empty(ch, M.shape[0]), f.new_empty(ch, W)
        mbuf = f.new_empty(ch, 3)
        for c0 in range(0, n, ch):
            sl = slice(c0, min(n, c0 + ch))
            k = sl.stop - c0
            fc = f[sl]
            # SDF MLP
            q = torch.addmm(b, fc, M.t(), out=qbuf[:k])
            z = q[:, sb[0]]
            z.addmm_(x[sl], P.t())
            for l in range(nh):
                h, s = hs[l, sl], ss[l, sl]
                _softplus_with_slope(z, beta, h, s, tbuf[:k])
                if l < nh - 1:
                    z = q[:, sb[l + 1]]
                    z.addmm_(h, H[l].t())
                else:
                    torch.addmm(q[:, sb[-1]], h, H[l].t(), out=out[sl])
            if nh == 0:
                out[sl] = z
            if not normals:
                continue
            # analytic normal
            gc, m = g[sl], mbuf[:k]
            if nh == 0:
                gc.copy_(M[0].expand(k, C))
                m.copy_(P[0].expand(k, 3))
            else:
                dloc = ds[sl]
                torch.mul(ss[nh - 1, sl], H[-1][0], out=dloc[:, sb[nh - 1]])
                tmp = tbuf[:k]
                for l in range(nh - 1, 0, -1):
                    torch.mm(dloc[:, sb[l]], H[l - 1], out=tmp)
                    torch.mul(ss[l - 1, sl], tmp, out=dloc[:, sb[l - 1]])
                torch.addmm(M[sb[-1].start], dloc, M[: nh * W], out=gc)
                torch.mm(dloc[:, sb[0]], P, out=m)
            dwb = corners.dw_rows(sl)
            jc = corners.blend_rows(table, sl, dwb)
            jac.append(jc)
            dws.append(dwb)
            nc = normal[sl]
            torch.bmm(jc, gc[:, :, None], out=nc[:, :, None])
            nc.mul_(1.0 / scale).add_(m)
            if not rgb_on:
                continue
            # RGB MLP
            u = ubuf[:k]
            u[:, 0:3] = dirs[sl]
            u[:, 3:6] = nc
            u[:, 6:] = out[sl, 1:]
            a = torch.addmm(c, fc, Mf.t(), out=abuf[:k])
            a.addmm_(u, Mu.t())
            z = a[:, rb[0]]
            z.addmm_(x[sl], Pr.t())
            for l in range(nr):
                h = hr[l, sl]
                torch.clamp(z, min=0.0, out=h)
                z = a[:, rb[l + 1]]
                z.addmm_(h, Hr[l].t())
            torch.sigmoid(z, out=rgb[sl])
        ctx.cfg, ctx.corners, ctx.jac, ctx.dws, ctx.ch = cfg, corners, jac, dws, ch
        saved = [f, x, dirs, hs, ss, out]
        if normals:
            saved += [g, normal] + ([ds] if ds is not None else [])
        if rgb_on:
            saved += [hr, rgb]
        ctx.n_saved = len(saved)
        ctx.save_for_backward(*saved, *params)
        outputs = [out[:, 0]]
        if normals:
            outputs.append(normal)
        if rgb_on:
            outputs.append(rgb)
        return tuple(outputs)

    @staticmethod
    @once_differentiable
    def backward(ctx, *grads):
        if ctx.native:
            return _native_backward(ctx, grads)
        cfg: FusedConfig = ctx.cfg
        W, O, nh, beta, normals, rgb_on, Wr, nr, scale = cfg
        saved = ctx.saved_tensors
        ns = ctx.n_saved
        f, x, dirs, hs, ss, out = saved[:6]
        i = 6
        if normals:
            g, normal = saved[i : i + 2]
            i += 2
            jac = ctx.jac
            ds = None
            if nh:
                ds = saved[i]
                i += 1
        if rgb_on:
            hr, rgb = saved[i : i + 2]
            i += 2
        params = saved[ns:]
        M, b, P = params[:3]
        H = params[3 : 3 + nh]
        g_sdf = grads[0]
        g_n = grads[1] if normals else None
        g_rgb = grads[-1] if rgb_on else None
        n, C = f.shape
        sb = _blocks(nh, W, O)
        dM, db = torch.zeros_like(M), torch.zeros_like(b)
        dPt = P.new_zeros(P.shape[1], P.shape[0])  # d loss / d P, transposed ([3, W0] GEMMs are faster)
        dH = [torch.zeros_like(h) for h in H]
        grad_f = f.new_empty(n, C)
        ch = ctx.ch  # same blocks as the forward (per-block Jacobians)
        dqbuf = f.new_empty(ch, M.shape[0])
        hbuf, ebuf, cbuf = f.new_empty(ch, W), f.new_empty(ch, W), f.new_empty(ch, W)
        gnbuf = f.new_empty(ch, 3)
        rgb_grad = rgb_on and g_rgb is not None
        if rgb_on:
            Mf, Mu, c, Pr = params[3 + nh : 7 + nh]
            Hr = params[7 + nh :]
            rb = _blocks(nr, Wr, 3)
            dMf, dMu, dc = (torch.zeros_like(t) for t in (Mf, Mu, c))
            dPrt = Pr.new_zeros(Pr.shape[1], Pr.shape[0])
            dHr = [torch.zeros_like(h) for h in Hr]
            dabuf, rhbuf = f.new_empty(ch, Mf.shape[0]), f.new_empty(ch, Wr)
            ubuf, dubuf = f.new_empty(ch, Mu.shape[1]), f.new_empty(ch, Mu.shape[1])
        has_normal_grad = normals and (g_n is not None or rgb_grad)
        want_source = has_normal_grad and ctx.needs_input_grad[4]  # the slot: the normal's volume gradient
        if has_normal_grad and nh:
            Dbuf, secbuf = f.new_empty(ch, nh * W), f.new_empty(nh, ch, W)
        if want_source:
            u_all = f.new_empty(n, 8)
        for block, c0 in enumerate(range(0, n, ch)):
            sl = slice(c0, min(n, c0 + ch))
            k = sl.stop - c0
            fc, gf = f[sl], grad_f[sl]
            geo_grad = None
            gn = None
            # ---- RGB backward
            if rgb_grad:
                da = dabuf[:k]
                rc = rgb[sl]
                z = da[:, rb[-1]]
                torch.mul(rc, 1.0 - rc, out=z)
                z.mul_(g_rgb[sl])
                for l in range(nr, 0, -1):
                    h = hr[l - 1, sl]
                    dHr[l - 1].addmm_(z.t(), h)
                    hh = torch.mm(z, Hr[l - 1], out=rhbuf[:k])
                    zp = da[:, rb[l - 1]]
                    torch.ops.aten.threshold_backward.grad_input(hh, h, 0.0, grad_input=zp)
                    z = zp
                dPrt.addmm_(x[sl].t(), z)
                dc += da.sum(0)
                u = ubuf[:k]
                u[:, 0:3] = dirs[sl]
                u[:, 3:6] = normal[sl]
                u[:, 6:] = out[sl, 1:]
                dMf.addmm_(da.t(), fc)
                dMu.addmm_(da.t(), u)
                torch.mm(da, Mf, out=gf)
                du = torch.mm(da, Mu, out=dubuf[:k])
                gn = du[:, 3:6]
                geo_grad = du[:, 6:]
                if g_n is not None:
                    gn = torch.add(gn, g_n[sl], out=gnbuf[:k])
            elif g_n is not None:
                gn = g_n[sl]
            # ---- normal backward: n = d_0 P + (J^T g) / scale
            second = [None] * nh
            g_g = None
            if gn is not None:
                jc = jac[block]
                g_g = torch.mul(jc[:, 0], gn[:, 0:1])  # d loss / d g = J gn / scale
                g_g.addcmul_(jc[:, 1], gn[:, 1:2]).addcmul_(jc[:, 2], gn[:, 2:3]).mul_(1.0 / scale)
                if want_source:
                    torch.sum(ctx.dws[block] * gn[:, :, None], dim=1, out=u_all[sl])
                    u_all[sl].mul_(1.0 / scale)
                if nh == 0:
                    dM[0] += g_g.sum(0)
                    dPt[:, 0] += gn.sum(0)
                else:
                    D = Dbuf[:k]
                    dloc = ds[sl]
                    torch.mm(g_g, M[: nh * W].t(), out=D)
                    dM[: nh * W].addmm_(dloc.t(), g_g)
                    dM[sb[-1].start] += g_g.sum(0)
                    D[:, sb[0]].addmm_(gn, P.t())
                    dPt.addmm_(gn.t(), dloc[:, sb[0]])
                    for l in range(1, nh + 1):
                        Dp = D[:, sb[l - 1]]  # final d loss / d d_{l-1}
                        s = ss[l - 1, sl]
                        e, curv = ebuf[:k], cbuf[:k]
                        torch.mul(s, Dp, out=e)
                        torch.mul(s, s, out=curv)
                        torch.sub(s, curv, out=curv)  # s (1 - s); times beta below
                        sec = secbuf[l - 1, :k]
                        if l < nh:
                            dl = dloc[:, sb[l]]
                            D[:, sb[l]].addmm_(e, H[l - 1].t())
                            dH[l - 1].addmm_(dl.t(), e)
                            torch.mm(dl, H[l - 1], out=sec)
                            sec.mul_(Dp)
                        else:
                            dH[-1][0] += e.sum(0)
                            torch.mul(Dp, H[-1][0], out=sec)
                        sec.mul_(curv).mul_(beta)
                        second[l - 1] = sec
            # ---- SDF backward
            dq = dqbuf[:k]
            zhat = dq[:, sb[-1]]
            if g_sdf is not None:
                zhat[:, 0] = g_sdf[sl]
            else:
                zhat[:, 0] = 0.0
            if O > 1:
                if geo_grad is not None:
                    zhat[:, 1:] = geo_grad
                else:
                    zhat[:, 1:] = 0.0
            for l in range(nh, 0, -1):
                dH[l - 1].addmm_(zhat.t(), hs[l - 1, sl])
                hh = torch.mm(zhat, H[l - 1], out=hbuf[:k])
                zp = dq[:, sb[l - 1]]
                torch.mul(hh, ss[l - 1, sl], out=zp)
                if second[l - 1] is not None:
                    zp.add_(second[l - 1])
                zhat = zp
            dPt.addmm_(x[sl].t(), zhat)
            dM.addmm_(dq.t(), fc)
            db += dq.sum(0)
            if rgb_grad:
                gf.addmm_(dq, M)
            else:
                torch.mm(dq, M, out=gf)
        slot_v, slot_w = (g, u_all) if want_source else (None, None)
        grads_params = [dM, db, dPt.t(), *dH]
        if rgb_on:
            grads_params += [dMf, dMu, dc, dPrt.t(), *dHr]
        return (None, None, None, grad_f, slot_v, slot_w, None, None, *grads_params)


def _native_forward(ctx, cfg: FusedConfig, corners: Corners, table, f, x, dirs, params):
    nh = cfg.n_sdf
    prm = torch.cat([p.detach().reshape(-1) for p in params])
    U = params[4 + nh].shape[1] if cfg.rgb else 0
    f, x = f.contiguous(), x.contiguous()
    dirs = dirs.contiguous() if cfg.rgb else None
    jac = corners.blend(table, corners.dw) if cfg.normals else None  # [N, 3, C]
    out, normal, rgb = field_mlp.forward(cfg, prm, f, x, jac, dirs, U)
    ctx.cfg, ctx.corners, ctx.U = cfg, corners, U
    ctx.shapes = [p.shape for p in params]
    ctx.save_for_backward(f, x, dirs, jac, prm)
    outputs = [out[:, 0]]
    if cfg.normals:
        outputs.append(normal)
    if cfg.rgb:
        outputs.append(rgb)
    return tuple(outputs)


def _native_backward(ctx, grads):
    cfg: FusedConfig = ctx.cfg
    corners: Corners = ctx.corners
    f, x, dirs, jac, prm = ctx.saved_tensors
    g_sdf = grads[0].contiguous() if grads[0] is not None else None
    g_n = grads[1] if cfg.normals else None
    g_rgb = grads[-1] if cfg.rgb else None
    g_n = g_n.contiguous() if g_n is not None else None
    g_rgb = g_rgb.contiguous() if g_rgb is not None else None
    want_source = cfg.normals and (g_n is not None or g_rgb is not None) and ctx.needs_input_grad[4]
    dw = corners.dw.contiguous() if want_source else None  # dw None: no splat source (g, u None)
    grad_f, dprm, g, u = field_mlp.backward(cfg, prm, f, x, jac, dirs, ctx.U, g_sdf, g_n, g_rgb, dw)
    grads_params, i = [], 0
    for shape in ctx.shapes:
        k = shape.numel()
        grads_params.append(dprm[i : i + k].view(shape))
        i += k
    return (None, None, None, grad_f, g, u, None, None, *grads_params)
