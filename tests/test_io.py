import numpy as np
import pytest

from waterseg import DataError
from waterseg.io import atomic_open, atomic_write_text, read_image, write_image


def test_atomic_open_keeps_old_file_on_failure(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old\n")
    with pytest.raises(RuntimeError), atomic_open(p, "w") as fh:
        fh.write("half a fi")
        raise RuntimeError("interrupted")
    assert p.read_text() == "old\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.txt"]  # no temporary left behind
    atomic_write_text(p, "new\n")
    assert p.read_text() == "new\n"


def test_image_roundtrip_rgb_order(tmp_path):
    img = np.zeros((4, 5, 3), np.uint8)
    img[..., 0] = 200  # red
    write_image(tmp_path / "a" / "x.png", img)
    back = read_image(tmp_path / "a" / "x.png")
    assert np.array_equal(back, img)
    grey = read_image(tmp_path / "a" / "x.png", grey=True)
    assert grey.shape == (4, 5)


def test_read_image_errors_name_the_file(tmp_path):
    with pytest.raises(DataError, match="missing.png: file not found"):
        read_image(tmp_path / "missing.png")
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg at all")
    with pytest.raises(DataError, match="bad.jpg: cannot decode"):
        read_image(bad)


def test_a_broken_image_never_reaches_a_wrapped_pillow(tmp_path, monkeypatch):
    """ultralytics (the fastsam extra) wraps Pillow's Image.open with one that, on a file Pillow cannot
    identify, tries to pip-install a HEIF plugin: read_image's header check uses Pillow's own opener."""
    from PIL import Image

    calls = []

    def wrapped(*args, **kwargs):  # an unknown wrapper, as another library might install
        calls.append(args)
        raise AssertionError("the wrapped opener was called")

    wrapped.__module__ = "some_library.patches"
    monkeypatch.setattr(Image, "open", wrapped)
    for name, data in (
        ("empty.png", b""),
        ("junk.png", b"\x89PNG\r\n\x1a\nnot a png"),
        ("text.jpg", b"hello"),
    ):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DataError, match="cannot decode image") as exc:
            read_image(tmp_path / name)
        assert name in str(exc.value)
    assert not calls
    img = np.zeros((8, 12, 3), np.uint8)
    write_image(tmp_path / "ok.png", img)
    assert read_image(tmp_path / "ok.png").shape == (8, 12, 3)  # OpenCV alone decides
