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
