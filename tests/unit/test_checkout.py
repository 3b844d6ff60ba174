"""A second checkout (a git worktree) run with this environment imports its own callbacks, not the installed ones."""
from __future__ import annotations

import shutil
import subprocess
import sys

from tests.conftest import ROOT


def _checkout(root, marker: str):
    (root / "unipad").mkdir(parents=True)
    shutil.copy(ROOT / "unipad" / "__init__.py", root / "unipad" / "__init__.py")
    (root / "callbacks").mkdir()
    (root / "callbacks" / "__init__.py").write_text("")
    (root / "callbacks" / "marker.py").write_text(f"WHICH = {marker!r}\n")
    (root / "pyproject.toml").write_text("")


def _which(cwd) -> str:
    out = subprocess.run([sys.executable, "-c", "import unipad.callbacks.marker as m; print(m.WHICH, m.__file__)"],
                         cwd=cwd, capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr[-800:]
    return out.stdout.strip()


def test_unipad_callbacks_is_the_running_checkouts_own_folder(tmp_path):
    # the environment's editable install maps unipad.callbacks to ROOT/callbacks, which has no marker module
    _checkout(tmp_path / "wt", "worktree")
    assert _which(tmp_path / "wt") == f"worktree {tmp_path / 'wt' / 'callbacks' / 'marker.py'}"


def test_an_installed_package_keeps_its_own_callbacks(tmp_path):
    _checkout(tmp_path / "site", "checkout")
    inside = tmp_path / "site" / "unipad" / "callbacks"  # as a regular install lays it out
    inside.mkdir()
    (inside / "__init__.py").write_text("")
    (inside / "marker.py").write_text("WHICH = 'installed'\n")
    assert _which(tmp_path / "site") == f"installed {inside / 'marker.py'}"
