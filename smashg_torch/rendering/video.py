"""Writing rendered frames: H.264 mp4, GIF, a folder of PNGs -- all or nothing.

Every output is written under a temporary name next to its destination and renamed into
place only when every frame of every output has been written, so a failure (an exception,
a bad frame, Ctrl-C) never leaves a partial video, GIF or frame folder behind.

mp4 goes through imageio-ffmpeg's bundled ffmpeg (libx264, yuv420p); without imageio-ffmpeg,
through OpenCV's ``mp4v`` (MPEG-4 part 2). GIF goes through Pillow, PNGs through OpenCV.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..errors import RenderError
from ..fileio import umask

_FRAME_NAME = re.compile(r"frame_\d+\.png")
FRAME_PATTERN = "frame_{:05d}.png"


def mp4_codec() -> str:
    """``h264`` when imageio-ffmpeg is importable, else ``mp4v`` (OpenCV)."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return "mp4v"
    return "h264"


def check_outputs(mp4=None, gif=None, frames_dir=None) -> None:
    """Raise :class:`RenderError` for outputs that cannot be written (wrong suffix, a frame
    folder that holds other files, a destination that is a folder), before any rendering."""
    if mp4 is None and gif is None and frames_dir is None:
        raise RenderError("nothing to write: give an mp4, a GIF or a frames folder")
    for path, suffix in ((mp4, ".mp4"), (gif, ".gif")):
        if path is None:
            continue
        path = Path(path)
        if path.suffix.lower() != suffix:
            raise RenderError(f"{path}: expected a {suffix} file name")
        if path.is_dir():
            raise RenderError(f"{path}: is a folder")
    if frames_dir is not None:
        frames_dir = Path(frames_dir)
        if frames_dir.exists() and not frames_dir.is_dir():
            raise RenderError(f"{frames_dir}: exists and is not a folder")
        if frames_dir.is_dir():
            others = [p.name for p in frames_dir.iterdir() if not _FRAME_NAME.fullmatch(p.name)]
            if others:
                raise RenderError(f"{frames_dir}: holds files other than frame PNGs ({others[0]}, ...); refusing to replace it")


class _Mp4:
    def __init__(self, path: str, size: tuple[int, int], fps: float):
        width, height = size
        if width % 2 or height % 2:
            raise RenderError(f"mp4 needs an even width and height, got {width}x{height}")
        self.codec = mp4_codec()
        self.size = size
        if self.codec == "h264":
            import imageio_ffmpeg

            self._gen = imageio_ffmpeg.write_frames(
                path, size, fps=fps, codec="libx264", pix_fmt_out="yuv420p", quality=7,
                macro_block_size=2, ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])
            self._gen.send(None)
        else:
            self._cv = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), size)
            if not self._cv.isOpened():
                raise RenderError(f"{path}: OpenCV cannot open an mp4v writer")

    def write(self, frame: np.ndarray) -> None:
        if self.codec == "h264":
            self._gen.send(frame)
        else:
            self._cv.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self.codec == "h264":
            self._gen.close()
        else:
            self._cv.release()


class VideoOutputs:
    """Context manager collecting frames into any of ``mp4``, ``gif``, ``frames_dir``.

    ``write(frame)`` takes (H, W, 3) uint8 RGB frames of one size. Leaving the ``with``
    block normally renames every output into place; an exception removes them all.
    """

    def __init__(self, mp4=None, gif=None, frames_dir=None, fps: float = 15.0):
        check_outputs(mp4, gif, frames_dir)
        if not (np.isfinite(fps) and 0 < fps <= 240):
            raise RenderError(f"fps must be in (0, 240], got {fps}")
        self.mp4 = Path(mp4) if mp4 is not None else None
        self.gif = Path(gif) if gif is not None else None
        self.frames_dir = Path(frames_dir) if frames_dir is not None else None
        self.fps = float(fps)
        self.n_frames = 0
        self.size: tuple[int, int] | None = None
        self._tmp: dict[str, str] = {}
        self._mp4 = None
        self._gif_frames: list = []
        self._made_dirs: list[Path] = []  # folders made for the outputs (removed again on failure)

    # -- temporary names ---------------------------------------------------------------
    def _mkdir(self, folder: Path) -> None:
        folder = folder.absolute()
        missing = []
        while not folder.exists():
            missing.append(folder)
            folder = folder.parent
        for d in reversed(missing):
            d.mkdir(exist_ok=True)
            self._made_dirs.append(d)

    def _temp_file(self, path: Path) -> str:
        self._mkdir(path.parent)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
        os.close(fd)
        return tmp

    def _open(self, size: tuple[int, int]) -> None:
        self.size = size
        if self.mp4 is not None:
            self._tmp["mp4"] = self._temp_file(self.mp4)
            self._mp4 = _Mp4(self._tmp["mp4"], size, self.fps)
        if self.gif is not None:
            self._tmp["gif"] = self._temp_file(self.gif)
        if self.frames_dir is not None:
            parent = self.frames_dir.absolute().parent
            self._mkdir(parent)
            self._tmp["frames"] = tempfile.mkdtemp(dir=parent, prefix=f".{self.frames_dir.name}.")

    def write(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise RenderError(f"frames must be (H, W, 3) uint8, got {frame.dtype} {frame.shape}")
        size = (frame.shape[1], frame.shape[0])
        if self.size is None:
            self._open(size)
        elif size != self.size:
            raise RenderError(f"frame {self.n_frames} is {size[0]}x{size[1]}, earlier frames {self.size[0]}x{self.size[1]}")
        frame = np.ascontiguousarray(frame)
        if self._mp4 is not None:
            self._mp4.write(frame)
        if self.gif is not None:
            from PIL import Image

            self._gif_frames.append(Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.MEDIANCUT))
        if self.frames_dir is not None:
            out = os.path.join(self._tmp["frames"], FRAME_PATTERN.format(self.n_frames))
            if not cv2.imwrite(out, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
                raise RenderError(f"{out}: could not write the PNG")
        self.n_frames += 1

    def commit(self) -> dict[str, Path]:
        """Finish every output and rename it into place; returns {kind: path}."""
        if self.n_frames == 0:
            raise RenderError("no frames were rendered")
        if self._mp4 is not None:
            mp4, self._mp4 = self._mp4, None
            mp4.close()
        if self.gif is not None:
            first, *rest = self._gif_frames
            first.save(self._tmp["gif"], format="GIF", save_all=True, append_images=rest,
                       duration=max(20, round(1000 / self.fps)), loop=0, disposal=1)
            self._gif_frames = []
        done: dict[str, Path] = {}
        mode = 0o666 & ~umask()
        for kind, dest in (("mp4", self.mp4), ("gif", self.gif)):
            if dest is not None:
                os.chmod(self._tmp[kind], mode)
                os.replace(self._tmp.pop(kind), dest)
                done[kind] = dest
        if self.frames_dir is not None:
            os.chmod(self._tmp["frames"], 0o777 & ~umask())
            if self.frames_dir.exists():
                shutil.rmtree(self.frames_dir)
            os.replace(self._tmp.pop("frames"), self.frames_dir)
            done["frames"] = self.frames_dir
        return done

    def abort(self) -> None:
        """Drop every output (nothing is left on disk)."""
        if self._mp4 is not None:
            try:
                self._mp4.close()
            except Exception:
                pass
            self._mp4 = None
        self._gif_frames = []
        for kind, tmp in list(self._tmp.items()):
            if kind == "frames":
                shutil.rmtree(tmp, ignore_errors=True)
            elif os.path.exists(tmp):
                os.unlink(tmp)
        self._tmp.clear()
        for d in reversed(self._made_dirs):
            try:
                d.rmdir()  # only if still empty
            except OSError:
                pass
        self._made_dirs = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.outputs = self.commit()
            except BaseException:
                self.abort()
                raise
        else:
            self.abort()
        return False

