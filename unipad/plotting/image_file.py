"""Write a picture array to an image file atomically, with every failure raised naming the file.

``cv2.imwrite`` writes in place and answers a full disk or an unwritable folder with ``False`` (no exception),
so a caller that ignores it leaves a partial or missing picture silently. Here the image is encoded in memory
(``cv2.imencode``) and its bytes written through :func:`unipad.artifacts.checkpoint.atomic_path`: readers see
the old file or the whole new one; a full disk is an ``OSError`` naming the file (nothing half-written is left).
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from unipad.artifacts.checkpoint import atomic_path

__all__ = ["write_image"]


def write_image(path: str | os.PathLike, rgb: np.ndarray, params: Sequence[int] = ()) -> Path:
    """Write ``rgb`` ([H, W, 3] uint8, RGB order; or [H, W] grey) to ``path`` in the format of its suffix.

    ``params``: cv2 encoder flags (e.g. ``[cv2.IMWRITE_PNG_COMPRESSION, 3]``). Folders are created. Raises
    ``ValueError`` naming the file when cv2 cannot encode the array (bad shape / dtype / suffix), and the
    write's ``OSError`` (naming the file) on a full or read-only disk. Returns ``path``.
    """
    path = Path(path)
    img = np.asarray(rgb)
    if img.ndim == 3 and img.shape[-1] == 3:
        img = img[..., ::-1]  # cv2 encodes BGR
    elif img.ndim != 2:
        raise ValueError(f"{path}: expected an [H, W, 3] RGB or [H, W] grey image, got shape {tuple(img.shape)}")
    try:
        ok, buf = cv2.imencode(path.suffix or ".png", np.ascontiguousarray(img), list(params))
    except cv2.error as e:
        raise ValueError(f"{path}: cv2 could not encode a {img.dtype} {tuple(img.shape)} image as "
                         f"'{path.suffix}' ({str(e).strip().splitlines()[-1]})") from None
    if not ok:
        raise ValueError(f"{path}: cv2 could not encode a {img.dtype} {tuple(img.shape)} image as '{path.suffix}'")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return path
