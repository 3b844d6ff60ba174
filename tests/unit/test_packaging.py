"""The wheel built from this tree: everything under unipad/, the top-level callbacks/ folder as
``unipad.callbacks``, and no top-level ``callbacks`` module that could collide with another package."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# what the build reads: pyproject.toml names README.md as the long description
SOURCES = ["pyproject.toml", "README.md", "unipad", "callbacks"]


def _tree_files(folder: Path, prefix: str) -> set[str]:
    """Wheel names of the files under ``folder`` that an install must carry (sources and package data)."""
    return {f"{prefix}/{p.relative_to(folder).as_posix()}" for p in folder.rglob("*")
            if p.is_file() and p.suffix in (".py", ".c") and "__pycache__" not in p.parts}


def test_wheel_installs_callbacks_under_unipad(tmp_path):
    pytest.importorskip("setuptools")  # --no-build-isolation builds with the venv's setuptools, offline
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:  # build from a copy so no build/ folder is left in the checkout
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    "-w", str(tmp_path / "dist"), str(src)], check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("unipad-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        (top_level,) = [n for n in names if n.endswith(".dist-info/top_level.txt")]
        assert zf.read(top_level).decode().split() == ["unipad"]
    assert not [n for n in names if n.startswith("callbacks/")]
    # every package folder is in pyproject's explicit list, so no source file is left out of the wheel
    missing = (_tree_files(ROOT / "unipad", "unipad") | _tree_files(ROOT / "callbacks", "unipad/callbacks")) - names
    assert not missing, f"not in the wheel (add the package to [tool.setuptools] packages): {sorted(missing)}"
