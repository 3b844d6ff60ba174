"""Import Open3D robustly: every use of open3d in the package goes through ``import_open3d``.

``import open3d`` needs the system library ``libusb-1.0.so.0``, which a fresh machine often
lacks. The PyPI package ``libusb_package`` ships a copy; loading it with ``RTLD_GLOBAL``
before the import satisfies open3d's dynamic linker lookup.

A plain ``import open3d`` (TensorBoard's Open3D plugin, the docs' snippets) works too: the installed package
ships ``unipad_open3d_libusb.pth``, a startup hook that puts a finder first on ``sys.meta_path``; on the
first ``import open3d`` it calls :func:`preload_libusb` (the bundled copy, only when the system library does
not load); every other import, and every later one, passes through it untouched.
"""
from __future__ import annotations

import ctypes
import functools
import importlib
import os
import sys
from types import ModuleType

# the soname open3d's Linux wheels link against (a module constant so tests can simulate a missing one)
SYSTEM_LIBUSB = "libusb-1.0.so.0"
# class name of the sys.meta_path finder the startup hook (unipad_open3d_libusb.pth) installs
HOOK_NAME = "UnipadOpen3DHook"

_FIX = (
    "open3d could not be imported because libusb-1.0.so.0 is missing: install it with "
    "`apt-get install -y libusb-1.0-0` (or `pip install libusb-package`)"
)


def _libusb_package_path() -> str | None:
    """Path of the libusb shared library bundled with the ``libusb_package`` wheel, if any."""
    try:
        import libusb_package  # type: ignore[import-not-found]
    except ImportError:
        return None
    getter = getattr(libusb_package, "get_library_path", None)
    if getter is not None:
        try:
            path = getter()
        except Exception:  # noqa: BLE001 - fall back to scanning the package folder
            path = None
        if path:
            return str(path)
    pkg_dir = os.path.dirname(libusb_package.__file__)
    for name in sorted(os.listdir(pkg_dir)):
        if name.startswith("libusb") and ".so" in name:
            return os.path.join(pkg_dir, name)
    return None


def preload_libusb() -> str | None:
    """Make ``libusb-1.0.so.0`` resolvable for open3d before it is imported (what the startup hook calls).

    Loads nothing when the dynamic linker finds the system library (``SYSTEM_LIBUSB``) or off Linux;
    otherwise loads the ``libusb_package`` copy with ``RTLD_GLOBAL``.

    Returns:
        the bundled library's path when it was loaded, else None (system library present, not Linux, or
        no bundled copy: then ``import open3d`` fails as it would without this function).

    Raises:
        OSError: the bundled copy exists but does not load.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        ctypes.CDLL(SYSTEM_LIBUSB)
        return None
    except OSError:
        pass
    path = _libusb_package_path()
    if path is not None:
        ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
    return path


def _mentions_libusb(err: BaseException) -> bool:
    return "libusb" in str(err).lower()


@functools.lru_cache(maxsize=1)
def import_open3d() -> ModuleType:
    """Return the ``open3d`` module, preloading the bundled libusb if the system lacks it.

    Raises:
        ImportError: one line saying how to install the missing library.
    """
    try:
        return importlib.import_module("open3d")
    except (OSError, ImportError) as err:
        if not _mentions_libusb(err):
            raise
        first = err
    path = _libusb_package_path()
    if path is None:
        raise ImportError(_FIX) from first
    try:
        ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        return importlib.import_module("open3d")
    except (OSError, ImportError) as err:
        raise ImportError(f"{_FIX} (preloading {path} failed: {err})") from first
