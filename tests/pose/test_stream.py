"""The frame stream: a bounded, dropping reader thread; opening files and cameras."""
import time

import numpy as np
import pytest

from smashg_torch.pose.stream import FrameReader, StreamError, open_source, read_stream


def frames(n, shape=(8, 8, 3)):
    for k in range(n):
        yield k, np.full(shape, k % 256, np.uint8)


def test_a_slow_consumer_of_a_fast_source_drops_frames_and_the_buffer_stays_bounded():
    reader = FrameReader(frames(300), maxsize=3, drop=True)
    got = []
    for frame in reader:  # a slow "estimator": 2 ms a frame, the source gives them at once
        got.append(frame.index)
        time.sleep(0.002)
    reader.close()
    assert reader.max_buffered <= 3
    assert reader.read == 300
    assert reader.dropped > 0
    assert len(got) + reader.dropped == 300  # every frame is either processed or counted as dropped
    assert got == sorted(got) and got[-1] == 299  # in order, and the freshest frame is never the one dropped


def test_without_dropping_every_frame_arrives_in_order():
    reader = FrameReader(frames(50), maxsize=2, drop=False)
    got = [f.index for f in reader if time.sleep(0.001) is None]
    assert got == list(range(50))
    assert reader.dropped == 0 and reader.max_buffered <= 2


def test_paced_reading_takes_the_source_time():
    t0 = time.monotonic()
    got = list(FrameReader(frames(10), maxsize=20, drop=True, pace_fps=100.0))
    assert len(got) == 10 and time.monotonic() - t0 >= 0.085


def test_an_error_in_the_source_reaches_the_consumer():
    def broken():
        yield 0, np.zeros((4, 4, 3), np.uint8)
        raise RuntimeError("decoder failed")

    reader = FrameReader(broken(), maxsize=2)
    with pytest.raises(RuntimeError, match="decoder failed"):
        list(reader)


def test_a_buffer_needs_room():
    with pytest.raises(StreamError, match="at least 1"):
        FrameReader(frames(1), maxsize=0)


def test_bad_sources_are_one_clear_error(tmp_path):
    with pytest.raises(StreamError, match="no such file"):
        open_source(tmp_path / "missing.mp4")
    with pytest.raises(StreamError, match="is a folder"):
        open_source(tmp_path)
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(StreamError, match="cannot read it as a video"):
        open_source(junk)
    with pytest.raises(StreamError, match="empty"):
        open_source("  ")


class _NoCamera:
    def __init__(self, index):
        self.index, self.released = index, False

    def isOpened(self):
        return False

    def release(self):
        self.released = True


class _FakeCamera:
    def __init__(self, index):
        self.n = 0

    def isOpened(self):
        return True

    def get(self, prop):
        return 30.0

    def read(self):
        self.n += 1
        return (self.n <= 5), np.zeros((4, 4, 3), np.uint8)

    def release(self):
        pass


def test_a_camera_index_goes_through_videocapture_and_fails_clearly():
    with pytest.raises(StreamError, match="camera 3: cannot open it"):
        open_source("3", capture_factory=_NoCamera)
    src = open_source(0, capture_factory=_FakeCamera)
    assert src.is_camera and src.fps == 30.0
    reader = read_stream(src, realtime=False)
    assert reader.drop  # a camera never waits for the consumer
    got = [f.index for f in reader]
    assert got == sorted(got) and got[-1] == 4 and len(got) + reader.dropped == 5


def test_a_video_file_streams_all_its_frames(tmp_path):
    from support.videos import write_video

    path = write_video(tmp_path / "v.avi", [np.full((32, 32, 3), 10 * k, np.uint8) for k in range(12)], fps=15.0, fourcc="MJPG")
    src = open_source(path)
    assert not src.is_camera and abs(src.fps - 15.0) < 1e-6
    got = [f.index for f in read_stream(src, realtime=False)]
    assert got == list(range(12))
