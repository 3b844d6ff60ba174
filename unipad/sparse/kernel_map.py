"""Kernel maps of the torch-native sparse convs: which input site feeds which output site through which tap.

Sites are rows of integer coordinates [V, 4] (b, z, y, x) on a grid ``spatial_shape`` (Z, Y, X);
taps are numbered in flat (z-major) kernel order. A ``KernelMap`` (``unipad.sparse.tensor``) lists
the (src row, dst row) pairs grouped by tap; :func:`unipad.sparse.functional.apply_kernel_map`
runs a conv over it.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch

from unipad.sparse.tensor import KernelMap, KeyIndex, keys_to_coords, linear_keys, unique_keys


def _kernel_offsets(kernel_size: tuple[int, int, int], device: torch.device) -> torch.Tensor:
    """All kernel taps [K, 3] (kz, ky, kx) in flat (z-major) order, K = kz * ky * kx."""
    grids = torch.meshgrid(*[torch.arange(k, device=device) for k in kernel_size], indexing="ij")
    return torch.stack(grids, dim=-1).reshape(-1, 3)


def build_subm_map(
    coords: torch.Tensor,
    spatial_shape: Sequence[int],
    batch_size: int,
    kernel_size: tuple[int, int, int],
    dilation: tuple[int, int, int] = (1, 1, 1),
) -> KernelMap:
    """Kernel map of a submanifold conv on the sites ``coords`` [V, 4] (b, z, y, x).

    Only the upper half of the taps is searched: a pair (i <- j) at tap offset +d is the
    pair (j <- i) at the mirrored tap -d. The centre tap is the identity (no pairs stored).
    """
    if any(k % 2 == 0 for k in kernel_size):
        raise ValueError(f"kernel_size={list(kernel_size)}: SubMConv3d needs odd kernel sizes (a centre tap)")
    device = coords.device
    Z, Y, X = spatial_shape
    K = kernel_size[0] * kernel_size[1] * kernel_size[2]
    centre = K // 2
    if K == 1:
        empty = coords.new_zeros(0)
        return KernelMap(empty, empty, (0, 0), coords.shape[0], identity_offset=0)
    taps = _kernel_offsets(kernel_size, device)
    reach = [(k // 2) * d for k, d in zip(kernel_size, dilation)]
    delta = (taps - torch.tensor([k // 2 for k in kernel_size], device=device)) * torch.tensor(dilation, device=device)
    upper = delta[centre + 1:]  # [H, 3] (dz, dy, dx), H = K // 2
    # keys in a grid padded by the kernel reach: a shifted key never wraps into another
    # row / frame, and shifts that leave the grid land in the empty padding (no bounds checks)
    padded = (Z + 2 * reach[0], Y + 2 * reach[1], X + 2 * reach[2])
    shifted = coords + torch.tensor([0, *reach], device=device)
    keys = linear_keys(shifted, padded)
    index = KeyIndex(keys, batch_size * padded[0] * padded[1] * padded[2])
    dkey = (upper[:, 0] * padded[1] + upper[:, 1]) * padded[2] + upper[:, 2]  # linear shift per tap
    rows = index.find(keys[None, :] + dkey[:, None])  # [H, V] neighbour row or -1
    hit = rows >= 0
    counts = hit.sum(1)
    # taps centre+1+h: out[i] += in[j] W ; mirrored taps centre-1-h: out[j] += in[i] W
    h_up, i_up = hit.nonzero(as_tuple=True)
    j_up = rows[h_up, i_up]
    hit_low, rows_low = hit.flip(0), rows.flip(0)  # lower taps come in reverse h order
    h_low, i_low = hit_low.nonzero(as_tuple=True)
    j_low = rows_low[h_low, i_low]
    seg = torch.cat([counts.flip(0), counts.new_zeros(1), counts]).tolist()
    bounds = [0]
    for n in seg:
        bounds.append(bounds[-1] + n)
    src = torch.cat([i_low, j_up])
    dst = torch.cat([j_low, i_up])
    return KernelMap(src, dst, tuple(bounds), coords.shape[0], identity_offset=centre)


def conv_output_shape(
    spatial_shape: Sequence[int],
    kernel_size: tuple[int, int, int],
    stride: tuple[int, int, int],
    padding: tuple[int, int, int],
    dilation: tuple[int, int, int],
) -> tuple[int, int, int]:
    """Output (Z, Y, X) of a conv, the formula of ``torch.nn.functional.conv3d``."""
    out = tuple(
        (d + 2 * p - dl * (k - 1) - 1) // s + 1
        for d, k, s, p, dl in zip(spatial_shape, kernel_size, stride, padding, dilation)
    )
    if min(out) <= 0:
        raise ValueError(
            f"spatial_shape={list(spatial_shape)}: too small for kernel_size={list(kernel_size)}, "
            f"stride={list(stride)}, padding={list(padding)} (output {list(out)})"
        )
    return out


def build_conv_map(
    coords: torch.Tensor,
    spatial_shape: Sequence[int],
    batch_size: int,
    kernel_size: tuple[int, int, int],
    stride: tuple[int, int, int],
    padding: tuple[int, int, int],
    dilation: tuple[int, int, int] = (1, 1, 1),
) -> tuple[torch.Tensor, tuple[int, int, int], KernelMap]:
    """Output sites and kernel map of a regular (strided) sparse conv.

    Input site i at tap k reaches output o when ``i = o * stride - padding + k * dilation``
    per axis with 0 <= o < out_shape. Returns (out_coords [U, 4] long sorted by key,
    out_shape (Z', Y', X'), kernel map with src = input rows, dst = output rows).
    """
    device = coords.device
    out_shape = conv_output_shape(spatial_shape, kernel_size, stride, padding, dilation)
    V = coords.shape[0]
    K = kernel_size[0] * kernel_size[1] * kernel_size[2]
    ok, pos = [], []
    for a in range(3):  # per axis: which taps land on an output position, and where
        taps = torch.arange(kernel_size[a], device=device)
        q = coords[None, :, 1 + a] + padding[a] - taps[:, None] * dilation[a]  # [k_a, V]
        o = torch.div(q, stride[a], rounding_mode="floor")
        ok.append((q >= 0) & (q - o * stride[a] == 0) & (o < out_shape[a]))
        pos.append(o)
    valid = ok[0][:, None, None, :] & ok[1][None, :, None, :] & ok[2][None, None, :, :]
    k, i = valid.reshape(K, V).nonzero(as_tuple=True)  # grouped by tap, input rows ascending
    ky_kx = kernel_size[1] * kernel_size[2]
    kz, ky, kx = k // ky_kx, (k // kernel_size[2]) % kernel_size[1], k % kernel_size[2]
    Zo, Yo, Xo = out_shape
    okey = ((coords[i, 0] * Zo + pos[0][kz, i]) * Yo + pos[1][ky, i]) * Xo + pos[2][kx, i]
    uniq, inverse = unique_keys(okey, batch_size * Zo * Yo * Xo)
    counts = torch.bincount(k, minlength=K).tolist()
    bounds = [0]
    for n in counts:
        bounds.append(bounds[-1] + n)
    kmap = KernelMap(i, inverse, tuple(bounds), int(uniq.numel()))
    return keys_to_coords(uniq, out_shape), out_shape, kmap


__all__ = ["build_subm_map", "build_conv_map", "conv_output_shape"]
