"""The build cache of the project's plain-C kernels: compile once per user, load through ctypes.

:func:`load_library` compiles a C file (no torch headers, so it builds in about a second) with the
system C compiler (``$CC``, else ``cc`` / ``gcc``), ``-march=native`` first and without it where that
fails, into a per-user cache (``$UNIPAD_CACHE_DIR`` or ``$XDG_CACHE_HOME/unipad``, else
``~/.cache/unipad``; libraries under ``kernels/``). The cache key is the source's bytes, the flags, the
compiler, the machine and the CPU's instruction-set flags; the build is written to a temporary file
renamed into place (atomic). The file name ends with the first 16 hex digits of the library's own
SHA-256 (``<stem>-<key>-<digest>.so``), and a cached library is loaded only when its bytes still hash
to its name: a truncated or damaged one (a full disk, a copy cut short) would otherwise kill the
process with SIGBUS inside ``dlopen`` or at its first call; it is removed and rebuilt instead, with
one warning naming the file.

:class:`LazyLibrary` builds and loads one library on first use; where no compiler is found or the
build fails, its ``available()`` is False after one warning and callers run their torch kernels.
``UNIPAD_NATIVE=0`` turns every compiled kernel off. Users: the trilinear lookup's kernels
(:mod:`unipad.ops.native`), the field MLP head (:mod:`unipad.ops.field_mlp`) and the synthetic
world's camera raycaster (``unipad.data.synthetic.sensors``).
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

__all__ = ["DTYPE_SUFFIX", "FLAGS", "LazyLibrary", "load_library"]

log = logging.getLogger(__name__)

FLAGS = ["-O3", "-std=c99", "-fPIC", "-shared", "-fno-math-errno"]
DTYPE_SUFFIX = {torch.float32: "_f32", torch.float64: "_f64"}  # the kernels' per-dtype symbol suffixes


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


def _build(cc: str, prefix: Path, source: Path, flags: tuple[str, ...] = ()) -> Path:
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
        return all(t.device.type == "cpu" and t.dtype in DTYPE_SUFFIX for t in tensors) and self.available()
