"""The compiled-kernel cache: a library whose bytes no longer hash to its name is rebuilt, never loaded.

A truncated ``.so`` in the cache (a full disk, a copy cut short) killed the run with SIGBUS and no message.
"""
import ctypes
import logging
import shutil

import pytest

from unipad.ops import build_cache

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")


def test_a_truncated_cached_library_is_rebuilt_with_a_warning(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("UNIPAD_CACHE_DIR", str(tmp_path))
    source = tmp_path / "answer.c"
    source.write_text("int answer(void) { return 42; }\n")
    lib = build_cache.load_library(source)
    lib.answer.restype = ctypes.c_int
    assert lib.answer() == 42
    [so] = (tmp_path / "kernels").glob("answer-*.so")
    assert so.stem.rsplit("-", 1)[1] == build_cache._digest(so)  # <stem>-<key>-<digest of its bytes>.so
    cut = so.with_suffix(".cut")  # a new file renamed over it: truncating the mapped one in place would SIGBUS here
    cut.write_bytes(so.read_bytes()[:100])  # an ELF header, then nothing
    cut.replace(so)
    with caplog.at_level(logging.WARNING):
        again = build_cache.load_library(source)
    again.answer.restype = ctypes.c_int
    assert again.answer() == 42
    assert any(f"compiled kernel cache {so}: damaged (100 bytes" in m and m.endswith("rebuilding it")
               for m in caplog.messages), caplog.messages
    [rebuilt] = (tmp_path / "kernels").glob("answer-*.so")
    assert rebuilt.stat().st_size > 100 and build_cache._digest(rebuilt) == rebuilt.stem.rsplit("-", 1)[1]
