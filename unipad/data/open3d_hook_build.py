"""Build step (a setuptools ``cmdclass``, named in pyproject.toml): install the open3d startup hook.

The hook's source, ``open3d_libusb_hook.pth.in`` next to this file (not named ``.pth`` in the tree), must sit as
``unipad_open3d_libusb.pth`` at the top of site-packages, where Python runs it at
start-up (see :mod:`unipad.data.open3d_import`). A regular wheel takes it from ``build_lib``; an editable wheel
(``pip install -e .``) is assembled from the install command's ``install_lib`` (the unpacked wheel), so the file
is copied there. Setuptools loads this module by path during a build; nothing imports it at run time.
"""
from __future__ import annotations

from pathlib import Path

from setuptools.command.build_py import build_py as _build_py

PTH = Path(__file__).resolve().with_name("open3d_libusb_hook.pth.in")
INSTALLED = "unipad_open3d_libusb.pth"  # the name site-packages runs at start-up


class build_py(_build_py):
    """``build_py`` that also puts :data:`PTH` at the root of the wheel as :data:`INSTALLED` (regular and editable)."""

    def run(self) -> None:
        super().run()
        if not PTH.is_file():
            raise FileNotFoundError(f"{PTH}: the open3d startup hook is missing from the source tree")
        root = self.get_finalized_command("install").install_lib if self.editable_mode else self.build_lib
        self.mkpath(str(root))
        self.copy_file(str(PTH), str(Path(root) / INSTALLED), preserve_mode=False)
