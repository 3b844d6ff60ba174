"""Compiled CPU kernels for the trilinear lookup's corner gather (blend) and volume-gradient splat.

``trilinear_kernels.c`` is plain C (no torch headers, so it compiles in about a second) built on
first use with the system C compiler (``$CC``, else ``cc`` / ``gcc``) into a per-user cache
(``$UNIPAD_CACHE_DIR`` or ``~/.cache/unipad``), keyed by the source, the flags and the CPU's
instruction-set flags, and written atomically (a temporary file renamed into place). The file name
ends with the first 16 hex digits of the library's own SHA-256 (``<stem>-<key>-<digest>.so``), and a
cached library is loaded only when its bytes still hash to its name: a truncated or damaged one (a
full disk, a copy cut short) would otherwise kill the process with SIGBUS inside ``dlopen`` or at
its first call; it is removed and rebuilt instead, with one warning naming the file. Calls go
through ctypes, which releases the GIL, so the work is split over ``torch.get_num_threads()``
worker threads (:mod:`unipad.fields.workers`): rows for the blend and the corner weights, channels
for the splat (no two threads write one cell).

Where no compiler is found or the build fails, :func:`available` is False after one warning and
the lookup uses its pure-torch kernels (the same values up to summation order).
``UNIPAD_NATIVE=0`` disables the kernels. CPU tensors of float32 / float64 only.
"""
from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import torch

from unipad.fields.workers import map_on_workers

__all__ = ["LazyLibrary", "available", "blend", "border_corners", "corner_weights", "load_library", "splat", "usable"]

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("trilinear_kernels.c")
FLAGS = ["-O3", "-std=c99", "-fPIC", "-shared", "-fno-math-errno"]
_SUFFIX = {torch.float32: "_f32", torch.float64: "_f64"}


def _cache_dir() -> Path:
    root = os.environ.get("UNIPAD_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "unipad"
    )
    return Path(root) / "kernels"


def _cpu_flags() -> str:
    """The CPU's instruction-set flags (``-march=native`` output depends on them)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor()


def _digest(path: str | os.PathLike) -> str:
    """First 16 hex digits of the SHA-256 of a file's bytes (the end of a cached library's name)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _cached(folder: Path, prefix: str) -> Path | None:
    """The cached library ``<prefix>-<digest>.so`` whose bytes hash to its name; damaged ones are removed (warned)."""
    for so in sorted(folder.glob(f"{prefix}-*.so")):
        if _digest(so) == so.stem.rsplit("-", 1)[-1]:
            return so
        log.warning("compiled kernel cache %s: damaged (%d bytes, not matching the checksum in its name); "
                    "rebuilding it", so, so.stat().st_size)
        so.unlink(missing_ok=True)
    return None


def _build(cc: str, prefix: Path, source: Path = SOURCE, flags: tuple[str, ...] = ()) -> Path:
    """Compile ``source`` into ``<prefix>-<digest>.so`` atomically (returned); tries ``-march=native`` first."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    errors = []
    for arch in (["-march=native"], []):
        fd, tmp = tempfile.mkstemp(dir=prefix.parent, suffix=".so.tmp")
        os.close(fd)
        try:
            res = subprocess.run([cc, *FLAGS, *flags, *arch, str(source), "-o", tmp], capture_output=True, text=True,
                                 check=False, timeout=120)
            if res.returncode == 0:
                out = prefix.with_name(f"{prefix.name}-{_digest(tmp)}.so")
                os.replace(tmp, out)
                return out
            errors.append(res.stderr.strip().splitlines()[-1:] or [f"exit {res.returncode}"])
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    raise RuntimeError(f"{cc} could not compile {source}: {errors}")


def load_library(source: Path, flags: tuple[str, ...] = ()) -> ctypes.CDLL:
    """Build (once, cached per user; ``flags`` added to FLAGS) and load the plain-C file ``source``.

    Raises RuntimeError / OSError where it cannot be built or loaded."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (set $CC or install gcc)")
    key = hashlib.sha256(
        source.read_bytes() + " ".join([cc, *FLAGS, *flags, platform.machine(), _cpu_flags()]).encode()
    ).hexdigest()[:16]
    prefix = _cache_dir() / f"{source.stem}-{key}"
    so = _cached(prefix.parent, prefix.name) if prefix.parent.is_dir() else None
    return ctypes.CDLL(str(so or _build(cc, prefix, source, flags)))


def _load() -> ctypes.CDLL:
    lib = load_library(SOURCE)
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    for sfx in _SUFFIX.values():
        getattr(lib, "blend" + sfx).argtypes = [p, p, p, p, i64, i64, i64, i64]
        getattr(lib, "splat" + sfx).argtypes = [p, p, p, p, i64, i64, i64, i64, i64]
        getattr(lib, "weights" + sfx).argtypes = [p, p, p, p, i64, i64, i64]
        getattr(lib, "border_corners" + sfx).argtypes = [p, p, p, i64, i64, i64, i64, i64]
    return lib


class LazyLibrary:
    """A compiled library built and loaded on its first use; where that fails, ``available()`` is False after
    one warning naming ``what`` (callers then run their torch kernels, with the same values)."""

    def __init__(self, load, what: str):
        self._load, self.what = load, what
        self._lock = threading.Lock()
        self.tried, self.lib = False, None

    def available(self) -> bool:
        """True when the library is loaded (builds it on the first call); ``UNIPAD_NATIVE=0`` turns it off."""
        if os.environ.get("UNIPAD_NATIVE", "1") == "0":
            return False
        with self._lock:
            if not self.tried:
                self.tried = True
                try:
                    self.lib = self._load()
                except (OSError, RuntimeError, subprocess.SubprocessError) as err:
                    log.warning("%s unavailable: %s", self.what, err)
        return self.lib is not None

    def usable(self, *tensors: torch.Tensor) -> bool:
        """Whether the library applies to these tensors (CPU, float32/float64) and is loaded."""
        return all(t.device.type == "cpu" and t.dtype in _SUFFIX for t in tensors) and self.available()


_LIB = LazyLibrary(_load, "compiled trilinear kernels (the torch kernels instead)")
available = _LIB.available
usable = _LIB.usable


def _kernel(name: str, dtype: torch.dtype):
    if not available():
        raise RuntimeError("unipad.fields.native: the compiled kernels are not available (see the log warning)")
    return getattr(_LIB.lib, name + _SUFFIX[dtype])


def _run(fn, ranges: list[tuple[int, int]]) -> None:
    """fn(lo, hi) for every non-empty range, one range per worker thread."""
    map_on_workers(lambda r: fn(*r), [r for r in ranges if r[1] > r[0]])


def _split(n: int, parts: int, align: int = 1) -> list[tuple[int, int]]:
    step = -(-n // max(parts, 1))
    step = -(-step // align) * align
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)] if n else []


def blend(table: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """out[p, g] = sum_k weights[p, g, k] * table[idx[p, k]]: table [R, C], idx [N, 8] int64,
    weights [N, G, 8] -> [N, G, C]."""
    n, g, _ = weights.shape
    c = table.shape[1]
    table, idx, weights = table.contiguous(), idx.contiguous(), weights.contiguous()
    out = table.new_empty(n, g, c)
    fn = _kernel("blend", table.dtype)
    args = (out.data_ptr(), table.data_ptr(), idx.data_ptr(), weights.data_ptr())
    _run(lambda lo, hi: fn(*args, lo, hi, g, c), _split(n, torch.get_num_threads(), 64))
    return out


def splat(n_rows: int, idx: torch.Tensor, sources: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """grad[idx[p, k]] += sum_s w_s[p, k] * v_s[p] for sources (v_s [N, C], w_s [N, 8]) -> [n_rows, C]."""
    vals = [v.contiguous() for v, _ in sources]
    wts = [w.to(vals[0].dtype).contiguous() for _, w in sources]
    n, c = vals[0].shape
    idx = idx.contiguous()
    grad = vals[0].new_zeros(n_rows, c)
    vp = (ctypes.c_void_p * len(vals))(*[v.data_ptr() for v in vals])
    wp = (ctypes.c_void_p * len(wts))(*[w.data_ptr() for w in wts])
    fn = _kernel("splat", grad.dtype)
    # channel blocks of 16 floats / 8 doubles: one 64-byte cache line per thread and table row
    align = 64 // grad.element_size()
    _run(lambda lo, hi: fn(grad.data_ptr(), idx.data_ptr(), vp, wp, len(vals), n, c, lo, hi),
         _split(c, torch.get_num_threads(), align))
    return grad


def corner_weights(ax: torch.Tensor, dax: torch.Tensor, selections: tuple[int, ...]) -> torch.Tensor:
    """Products of per-axis corner weights: ax, dax [N, 3, 2] (weights, derivatives) -> [N, G, 8] with
    out[p, g, 4 dz + 2 dy + dx] = z * y * x, axis a's factor from dax where bit a of selections[g] is set."""
    n = ax.shape[0]
    ax, dax = ax.contiguous(), dax.contiguous()
    sel = torch.tensor(selections, dtype=torch.int64)
    out = ax.new_empty(n, len(selections), 8)
    fn = _kernel("weights", ax.dtype)
    args = (out.data_ptr(), ax.data_ptr(), dax.data_ptr(), sel.data_ptr(), len(selections))
    _run(lambda lo, hi: fn(*args, lo, hi), _split(n, torch.get_num_threads(), 64))
    return out


def border_corners(grid: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Corners of ``grid_sample(bilinear, border, align_corners=False)`` on [N, h, w] maps for grid [N, M, 2]
    (normalised x, y): (idx [N * M, 8] int64 rows of the [N * h * w] channels-last table, weights [N * M, 8];
    nw, ne, sw, se, then four zero-weight pads), as :func:`splat` takes them."""
    n, m, _ = grid.shape
    grid = grid.contiguous()
    idx = torch.empty(n * m, 8, dtype=torch.int64)
    wts = grid.new_empty(n * m, 8)
    fn = _kernel("border_corners", grid.dtype)
    args = (idx.data_ptr(), wts.data_ptr(), grid.data_ptr(), m, h, w)
    _run(lambda lo, hi: fn(*args, lo, hi), _split(n * m, torch.get_num_threads(), 64))
    return idx, wts
