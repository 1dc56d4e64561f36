"""Videos from rendered frames: an animated GIF (Pillow) or an mp4 (imageio-ffmpeg).

Frames are the uint8 ``(H, W, 3)`` arrays of the environments' ``render_mode="rgb_array"``
(`supply_env.viz.plotting.ConfigurationRenderer`), all of one size. Pillow comes with
matplotlib, so GIFs can always be written; mp4 needs imageio-ffmpeg (and the ffmpeg binary it
bundles), installed by the ``video`` extra (``pip install 'supply_env[video]'``, through moviepy).

    with VideoWriter("episode.gif", fps=10) as video:
        for frame in frames:
            video.append(frame)

The file appears only when the block succeeds (written beside it under a temporary name,
then renamed), so an interrupted recording leaves no half-written video.
"""

from __future__ import annotations

import importlib.util
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import atomic_path

__all__ = ["GIF_PALETTE_FRAMES", "VIDEO_FORMATS", "VideoWriter", "missing_writer"]

VIDEO_FORMATS = {".gif": "Pillow", ".mp4": "imageio-ffmpeg"}
"""Video file suffixes this module writes -> the package that writes them."""

GIF_PALETTE_FRAMES = 8
"""Frames (evenly spaced, first and last included) a GIF's one palette is drawn from."""

_MODULES = {".gif": "PIL", ".mp4": "imageio_ffmpeg"}
_INSTALL = {".gif": "pip install pillow", ".mp4": "pip install 'supply_env[video]'"}


def missing_writer(path: str | Path) -> str | None:
    """Why frames cannot be written to ``path``, in one sentence, or None if they can: its
    suffix is not one of `VIDEO_FORMATS`, or the package that writes that format is not
    installed."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_FORMATS:
        return f"must end in {' or '.join(VIDEO_FORMATS)}, got {str(path)!r}"
    if importlib.util.find_spec(_MODULES[suffix]) is None:
        return f"writing {suffix} needs {VIDEO_FORMATS[suffix]}, which is not installed: {_INSTALL[suffix]}"
    return None


class VideoWriter(AbstractContextManager):
    """Frames appended one by one into a GIF or mp4 file at ``fps`` frames per second.

    A GIF keeps every frame in memory (3 bytes a pixel: for long episodes use a larger step
    between frames, or an mp4) and is written when the block ends, all frames on one
    256-colour palette drawn from up to `GIF_PALETTE_FRAMES` frames spread over the video,
    without dithering: one palette lets consecutive frames share their unchanged pixels (a
    smaller file), and a palette of the whole video keeps colours that appear only later; an
    mp4 (H.264, yuv420p) is streamed to ffmpeg as frames arrive. Frames must all have the
    first frame's size; an mp4's width and height must be even (the renderer's are).

    :param path: the video file; its suffix picks the format (`VIDEO_FORMATS`).
    :param fps: frames per second of playback.
    :raises ValueError: an unknown suffix, a writer that is not installed (`missing_writer`),
        or ``fps`` not positive.
    """

    def __init__(self, path: str | Path, fps: float = 10.0) -> None:
        problem = missing_writer(path)
        if problem is not None:
            raise ValueError(f"video file {problem}")
        if not fps > 0:
            raise ValueError(f"video fps must be positive, got {fps!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.frames = 0
        self.size: tuple[int, int] | None = None  # (height, width) of the first frame
        self._suffix = self.path.suffix.lower()
        self._atomic: Any = None  # atomic_path's context manager while the block runs
        self._tmp: Path | None = None
        self._images: list[Any] = []
        self._ffmpeg: Any = None

    def __enter__(self) -> VideoWriter:
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        return self

    def append(self, frame: np.ndarray) -> None:
        """Add one frame, uint8 ``(H, W, 3)`` (RGBA is reduced to RGB)."""
        if self._tmp is None:
            raise RuntimeError("VideoWriter.append() outside its with block")
        frame = np.ascontiguousarray(np.asarray(frame)[..., :3], dtype=np.uint8)
        if frame.ndim != 3:
            raise ValueError(f"a frame must be an (H, W, 3) image, got shape {frame.shape}")
        height, width = frame.shape[:2]
        if self.size is None:
            self.size = (height, width)
            if self._suffix == ".mp4":
                self._open_ffmpeg(width, height)
        elif (height, width) != self.size:
            raise ValueError(
                f"frame {self.frames} is {height}x{width} pixels, the first was {self.size[0]}x{self.size[1]}"
            )
        if self._suffix == ".gif":
            self._images.append(frame)
        else:
            self._ffmpeg.send(frame.tobytes())
        self.frames += 1

    def _open_ffmpeg(self, width: int, height: int) -> None:
        import imageio_ffmpeg

        assert self._tmp is not None
        self._ffmpeg = imageio_ffmpeg.write_frames(
            str(self._tmp),
            (width, height),
            fps=self.fps,  # pyright: ignore[reportArgumentType]  (documented "float or Fraction"; its default's inferred type is int)
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,  # the renderer's even sizes as they are, not resized to multiples of 16
            ffmpeg_log_level="error",
        )
        self._ffmpeg.send(None)  # starts ffmpeg

    def _finish(self) -> None:
        if self.frames == 0:
            raise ValueError(f"no frames to write to {str(self.path)!r}")
        if self._suffix == ".gif":
            from PIL import Image

            assert self._tmp is not None
            frames, self._images = self._images, []
            picks = np.unique(np.linspace(0, len(frames) - 1, min(GIF_PALETTE_FRAMES, len(frames))).round().astype(int))
            sample = Image.fromarray(np.concatenate([frames[i] for i in picks], axis=0))
            palette = sample.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
            first, *rest = (Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames)
            first.save(
                self._tmp, format="GIF", save_all=True, append_images=rest, duration=round(1000 / self.fps), loop=0
            )

    def _close_ffmpeg(self) -> None:
        if self._ffmpeg is not None:
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            ffmpeg.close()  # waits for ffmpeg to finish the file

    def __exit__(self, exc_type, exc, traceback) -> None:
        assert self._atomic is not None
        atomic, self._atomic = self._atomic, None
        try:
            if exc_type is None:
                self._finish()
                self._close_ffmpeg()
        except BaseException as error:
            self._close_ffmpeg()
            self._tmp = None
            atomic.__exit__(type(error), error, error.__traceback__)  # removes the temporary file
            raise
        self._close_ffmpeg()
        self._tmp = None
        atomic.__exit__(exc_type, exc, traceback)  # the rename, or the removal after an error
