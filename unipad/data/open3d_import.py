"""Import Open3D robustly: every use of open3d in the package goes through ``import_open3d``.

``import open3d`` needs the system library ``libusb-1.0.so.0``, which a fresh machine often
lacks. The PyPI package ``libusb_package`` ships a copy; loading it with ``RTLD_GLOBAL``
before the import satisfies open3d's dynamic linker lookup.
"""
from __future__ import annotations

import ctypes
import functools
import importlib
import os
from types import ModuleType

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
