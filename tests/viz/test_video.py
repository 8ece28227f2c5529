"""Videos: the encoder that takes frames one at a time, and the run's video, encoded while the run goes
(the same file as one made from the overlay files at the end)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from waterseg.results import FrameResult
from waterseg.run import run_sequence
from waterseg.run_config import RunOptions
from waterseg.sources import Frame, FrameRef
from waterseg.viz import VideoEncoder, write_video


def _picture(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (170, 190, 220)
    img[h // 2 :] = (30, 70, 10 * i)
    return img


def _count(path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_the_encoder_takes_frames_one_by_one_and_writes_atomically(tmp_path, suffix):
    path = tmp_path / f"v{suffix}"
    video = VideoEncoder(path, max_width=40)
    for i in range(4):  # the first frame sets the size (40 wide, even sides): the others are resized to it
        video.add(_picture(i) if i != 2 else _picture(i, 30, 50))
        assert not path.exists()  # the video appears whole, at the end
    assert video.close() == path and not video.tmp.exists() and video.frames == 4
    if suffix == ".mp4":
        assert _count(path) == 4
    else:
        import imageio.v3 as iio

        frames = iio.imread(path, index=None)
        assert frames.shape[:3] == (4, 30, 40)

    path.write_bytes(b"the video before")
    stopped = VideoEncoder(path)
    stopped.add(_picture(0))
    stopped.abort()  # nothing left behind, the file before kept
    assert path.read_bytes() == b"the video before" and not stopped.tmp.exists()
    with pytest.raises(ValueError, match="no frames"):
        VideoEncoder(tmp_path / "empty.mp4").close()


class _Toy:
    def reset(self) -> None:
        pass

    def close(self) -> None:
        pass

    def step(self, frame):
        labels = np.ones(frame.image.shape[:2], np.uint8)
        labels[:10] = 2
        return FrameResult(labels, labels.astype(np.float32) / 2, id=frame.id)


def _run(tmp_path, out, n, resume=False):
    def frames():
        for i in range(n):
            yield FrameRef(f"{i}", "", f"{i}", i, lambda i=i: Frame(_picture(i), id=str(i)))

    options = RunOptions(input=str(tmp_path / "in"), video="mp4", resume=resume)
    return run_sequence(frames(), lambda c: _Toy(), out, None, "toy", tmp_path / "in", options)


def test_a_runs_video_is_encoded_while_it_runs_and_is_the_video_of_its_overlays(tmp_path, monkeypatch):
    """The overlays go to the encoder as they are written: the end of the run makes no video of files,
    and the video is the one made of the overlay files. A resumed run (frames kept from before) makes its
    video of every overlay file at the end."""
    import waterseg.viz as viz
    from waterseg.run.folder import MANIFEST

    made = []
    real = viz.write_video

    def counted(paths, path, *a, **k):
        made.append(len(paths))
        return real(paths, path, *a, **k)

    monkeypatch.setattr(viz, "write_video", counted)
    out = tmp_path / "o"
    summary = _run(tmp_path, out, 5)
    assert summary["video"] == "video.mp4" and made == [] and _count(out / "video.mp4") == 5
    assert "video.mp4" in json.loads((out / MANIFEST).read_text())["files"]  # the run's file
    recs = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    write_video([out / r["overlay"] for r in recs], tmp_path / "from_files.mp4")
    assert (out / "video.mp4").read_bytes() == (tmp_path / "from_files.mp4").read_bytes()
    assert not list(out.glob(".video*"))

    lines = (out / "frames.jsonl").read_text().splitlines()
    (out / "frames.jsonl").write_text("\n".join(lines[:3]) + "\n")  # frames 3 and 4 are run again
    summary = _run(tmp_path, out, 5, resume=True)
    assert summary["video"] == "video.mp4" and made == [5] and _count(out / "video.mp4") == 5
    assert not list(out.glob(".video*"))
