"""Videos of a run: the imagination stacked above the real world, streamed into run.mp4 (imageio's
ffmpeg plugin, when imageio-ffmpeg is installed) or run.gif, with a progress line on stderr."""

from __future__ import annotations

import contextlib
import errno
import importlib.util
import math
import os
import pathlib
import shutil
import sys
import time as _time

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.render.raster import WINDOW_WIDTH, Stacked


def has_ffmpeg() -> bool:
    """Whether ffmpeg is at hand (imageio-ffmpeg): videos are MP4 with it, GIF without."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


class _GifWriter:
    """Streams frames into a GIF (each frame its own palette), so memory does not grow with length."""

    def __init__(self, path: pathlib.Path, fps: int):
        self._fp = open(path, "wb")
        self._duration = round(1000 / fps)
        self._first = True

    def append(self, frame: np.ndarray) -> None:
        from PIL import GifImagePlugin, Image

        im = Image.fromarray(frame).quantize(256, method=Image.Quantize.FASTOCTREE,
                                             dither=Image.Dither.NONE)
        if self._first:
            header, _ = GifImagePlugin.getheader(im, info={"loop": 0, "duration": self._duration})
            for chunk in header:
                self._fp.write(chunk)
            self._first = False
        for chunk in GifImagePlugin.getdata(im, duration=self._duration, include_color_table=True):
            self._fp.write(chunk)

    def close(self) -> None:
        self._fp.write(b";")
        self._fp.close()


class _Mp4Writer:
    """imageio's pipe to ffmpeg, which writes the file. ffmpeg's own lines are silenced: when it
    fails (a full disk, mostly) the pipe breaks and imageio raises an OSError holding ffmpeg's whole
    command line; it is raised again here as one short OSError, naming a full disk as such."""

    def __init__(self, path: pathlib.Path, fps: int):
        import imageio.v2 as iio2

        self._dir = path.parent
        self._writer = iio2.get_writer(str(path), format="FFMPEG", fps=fps, codec="libx264",
                                       quality=7, macro_block_size=2, pixelformat="yuv420p",
                                       ffmpeg_log_level="quiet")

    def _failed(self, e: OSError) -> OSError:
        if shutil.disk_usage(self._dir).free < 2**20:
            return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return OSError(e.errno, "ffmpeg failed: " + (str(e).strip().splitlines() or ["?"])[0])

    def append(self, frame: np.ndarray) -> None:
        try:
            self._writer.append_data(frame)
        except OSError as e:
            raise self._failed(e) from None

    def close(self) -> None:
        try:
            self._writer.close()
        except OSError as e:
            raise self._failed(e) from None


class _Progress:
    """A one-line progress report on stderr: redrawn in place on a terminal, every 10% otherwise."""

    def __init__(self, what: str, total: int, stream=None):
        self.what, self.total = what, max(1, total)
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0
        self._start = _time.perf_counter()

    def update(self, done: int) -> None:
        pct = 100 * done // self.total
        if self.tty:
            if pct != self._last or done == self.total:
                print(f"\r{self.what}: frame {done}/{self.total} ({pct}%)", end="",
                      file=self.stream, flush=True)
        elif pct // 10 != self._last // 10 or done == self.total:
            print(f"{self.what}: frame {done}/{self.total} ({pct}%)", file=self.stream, flush=True)
        self._last = pct

    def done(self) -> None:
        secs = _time.perf_counter() - self._start
        end = "\n" if self.tty else ""
        print(f"{end}{self.what}: done in {secs:.1f} s", file=self.stream, flush=True)


class VideoRecorder:
    """Collects the real robot's moves (and each planning cycle's final imagined generation) and, on
    close(), renders them at FRAME_RATE frames per second of simulated time into run.mp4 (imageio's
    ffmpeg plugin, when imageio-ffmpeg is installed) or else run.gif.

    path: an output directory (the file is run.mp4 / run.gif inside it) or a file name whose suffix
    is replaced by the format actually written (".gif" asks for a GIF even when ffmpeg exists).
    every: keep only every N-th move (the first move is always kept). Moves are stored as qpos
    arrays (float32) and drawn at close(), so recording costs the planner almost nothing.
    """

    def __init__(self, real_model: mujoco.MjModel, imagined_model: mujoco.MjModel, path, every: int = 1,
                 size: tuple[int, int] = (640, 480), *, width: float = WINDOW_WIDTH, progress=True):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        W, H = int(size[0]), int(size[1])
        if W < 16 or H < 16:
            raise ValueError(f"video size must be at least 16 x 16 pixels, got {W} x {H}")
        self.size = (W + W % 2, H + H % 2)  # H.264 wants even sides
        self.real_model, self.imagined_model = real_model, imagined_model
        self.every = int(every)
        self.width = width
        self.progress = progress
        self.requested = pathlib.Path(path)
        self.path: pathlib.Path | None = None  # what close() wrote
        self._moves: list[tuple] = []
        self._count = 0

    @property
    def moves(self) -> int:
        """Moves kept so far."""
        return len(self._moves)

    @property
    def frames(self) -> int:
        """Frames the video will have."""
        return sum(len(m[0]) for m in self._moves)

    def add_move(self, real_frames, ghost_frames=None, fittest: int | None = None, t0: float = 0.0):
        """real_frames: (50, nq) real qpos; ghost_frames: (p, 50, nq) imagined qpos or None; fittest:
        the winner's index in ghost_frames; t0: real time (s) at the move's start."""
        keep = self._count % self.every == 0
        self._count += 1
        if not keep:
            return
        real = np.asarray(real_frames, np.float32)
        if real.ndim != 2 or real.shape[1] != self.real_model.nq:
            raise ValueError(f"real_frames must be (frames, {self.real_model.nq}), got {real.shape}")
        ghosts = None
        if ghost_frames is not None:
            ghosts = np.asarray(ghost_frames, np.float32)
            if ghosts.ndim != 3 or ghosts.shape[1] != real.shape[0] or \
                    ghosts.shape[2] != self.imagined_model.nq:
                raise ValueError(f"ghost_frames must be (p, {real.shape[0]}, "
                                 f"{self.imagined_model.nq}), got {ghosts.shape}")
            if fittest is not None and not 0 <= int(fittest) < ghosts.shape[0]:
                raise ValueError(f"fittest {fittest} is not an index of {ghosts.shape[0]} ghosts")
        self._moves.append((real, ghosts, None if fittest is None else int(fittest), float(t0)))

    def _target(self) -> tuple[pathlib.Path, str]:
        p = self.requested
        if p.suffix.lower() in (".mp4", ".gif"):
            fmt = "gif" if p.suffix.lower() == ".gif" or not has_ffmpeg() else "mp4"
            return p.with_suffix("." + fmt), fmt
        fmt = "mp4" if has_ffmpeg() else "gif"
        return p / f"run.{fmt}", fmt

    def close(self) -> pathlib.Path | None:
        """Renders and writes the video; returns its path (None when no move was recorded)."""
        if self.path is not None or not self._moves:
            return self.path
        target, fmt = self._target()
        target.parent.mkdir(parents=True, exist_ok=True)
        stacked = Stacked(self.real_model, self.imagined_model, self.size, width=self.width)
        total = self.frames
        progress = _Progress(f"video {target.name}", total) if self.progress else None
        # Not io.write_text: the writer (ffmpeg, or the GIF encoder) streams frames into the file
        # through the whole render, so it is handed the temporary path itself.
        tmp = target.with_name(f".{target.stem}.{os.getpid()}.tmp{target.suffix}")
        writer = _Mp4Writer(tmp, constants.FRAME_RATE) if fmt == "mp4" else \
            _GifWriter(tmp, constants.FRAME_RATE)
        done = 0
        camera = None
        last_end = None
        half_window = 0.25 * self.width
        try:
            for real, ghosts, fittest, t0 in self._moves:
                if last_end is None or abs(t0 - last_end) > 1e-6:
                    camera = None  # a skipped stretch: cut, don't pan
                for i, q in enumerate(real):
                    x = stacked.real.chassis_x(q)
                    if not math.isfinite(x):
                        x = camera if camera is not None else 0.0
                    camera = x if camera is None else camera + 0.08 * (x - camera)
                    camera = min(max(camera, x - half_window), x + half_window)
                    g = None if ghosts is None else ghosts[:, i]
                    t = t0 + (i + 1) / constants.FRAME_RATE
                    writer.append(stacked.frame(q, g, fittest, time=t, camera_x=camera))
                    done += 1
                    if progress:
                        progress.update(done)
                last_end = t0 + len(real) / constants.FRAME_RATE
            writer.close()  # flushes: a full disk may refuse the last bytes here
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(Exception):  # the first error is the one to tell
                writer.close()
            tmp.unlink(missing_ok=True)
            raise
        if progress:
            progress.done()
        self.path = target
        return target

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is None:
            self.close()
