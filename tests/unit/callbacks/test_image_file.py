"""Pictures are written atomically: a full disk raises naming the file and leaves the old picture or none."""
import errno
import os
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from unipad.callbacks.render_maps import RenderMaps

from unipad.artifacts import checkpoint
from unipad.plotting.image_file import write_image

REAL_FOLLOW_UMASK = checkpoint.follow_umask
RGB = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3) * 4


def _full_disk(tmp):  # at the rename: half the temp file written, then no space (write() / fsync() name no file)
    os.truncate(tmp, os.path.getsize(tmp) // 2)
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_write_image_round_trips_rgb_and_grey(tmp_path):
    write_image(tmp_path / "a" / "rgb.png", RGB)  # folders created
    assert np.array_equal(cv2.imread(str(tmp_path / "a" / "rgb.png"))[..., ::-1], RGB)  # RGB in, RGB back
    write_image(tmp_path / "grey.png", RGB[..., 0])
    assert np.array_equal(cv2.imread(str(tmp_path / "grey.png"), cv2.IMREAD_UNCHANGED), RGB[..., 0])


def test_a_full_disk_keeps_the_old_picture_and_names_the_file(tmp_path, monkeypatch):
    path = tmp_path / "p.png"
    write_image(path, RGB)
    before = path.read_bytes()
    monkeypatch.setattr(checkpoint, "follow_umask", _full_disk)
    with pytest.raises(OSError, match="No space left on device") as e:
        write_image(path, 255 - RGB)
    assert e.value.filename == str(path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["p.png"]


@pytest.mark.parametrize("img, suffix", [(np.zeros((4, 5, 2), np.uint8), ".png"), (RGB, ".nope")])
def test_an_image_cv2_cannot_encode_is_one_line_naming_the_file(tmp_path, img, suffix):
    path = tmp_path / f"p{suffix}"
    with pytest.raises(ValueError, match=f"^{path}: ") as e:
        write_image(path, img)
    assert "\n" not in str(e.value) and not list(tmp_path.iterdir())


def test_render_maps_on_a_full_disk_raises_naming_the_png_and_leaves_none(tmp_path, monkeypatch):
    maps = RenderMaps()
    monkeypatch.setattr(maps, "render", lambda pl_module, batch, caption: {"depth": RGB})
    trainer = SimpleNamespace(sanity_checking=False, is_global_zero=True, max_epochs=2, current_epoch=0, global_step=3,
                              default_root_dir=str(tmp_path), loggers=[])
    maps._batch = SimpleNamespace(lidar2img=np.eye(4))
    monkeypatch.setattr(checkpoint, "follow_umask", _full_disk)
    png = tmp_path / "renders" / "depth_epoch000_step000003.png"
    with pytest.raises(OSError, match="No space left on device") as e:
        maps.on_validation_epoch_end(trainer, None)
    assert e.value.filename == str(png) and not list((tmp_path / "renders").iterdir())
    monkeypatch.setattr(checkpoint, "follow_umask", REAL_FOLLOW_UMASK)
    maps._batch = SimpleNamespace(lidar2img=np.eye(4))
    maps.on_validation_epoch_end(trainer, None)  # space again
    assert maps.written == [png] and np.array_equal(cv2.imread(str(png))[..., ::-1], RGB)
