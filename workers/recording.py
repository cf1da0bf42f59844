"""``--evaluate ... --record out.gif``: an animated GIF of the episodes, from the env's own render.

Frames are shrunk as they arrive and thinned by half whenever twice MAX_FRAMES have piled up, so
a long evaluation stays small in memory and on disk (a README-sized GIF, no ffmpeg).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

#: At most this many frames in the GIF; longer evaluations keep every k-th frame.
MAX_FRAMES = 120
#: Longest side of a frame, in pixels.
MAX_SIDE = 200
#: Browsers play GIF frames shorter than 20 ms at 100 ms; 40 ms keeps the speed true.
MIN_FRAME_MS = 40


def check_record_path(path: str) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".gif":
        raise ValueError(f"--record writes an animated GIF: give a file name ending in .gif "
                         f"(got {path!r})")
    return p


class GifRecorder:
    """Call it once per env step (and after each reset); ``save`` writes the GIF."""

    def __init__(self, env, path: Path, max_side: int = MAX_SIDE, max_frames: int = MAX_FRAMES):
        self.env, self.path = env, Path(path)
        self.max_side, self.max_frames = max_side, max_frames
        fps = float(env.metadata.get("render_fps") or 25)
        self.frame_s = 1.0 / fps
        # Whole env steps per kept frame: at least what MIN_FRAME_MS needs.
        self.stride = max(1, int(np.ceil(MIN_FRAME_MS / 1000 * fps)))
        self.frames: list[np.ndarray] = []
        self.calls = 0

    def __call__(self) -> None:
        if self.calls % self.stride == 0:
            self.frames.append(self._shrink(self.env.render()))
            if len(self.frames) >= 2 * self.max_frames:
                self.frames, self.stride = self.frames[::2], self.stride * 2
        self.calls += 1

    def _shrink(self, frame) -> np.ndarray:
        if frame is None:
            raise ValueError("the env's render() returned nothing; --record needs an env with "
                             "render_mode='rgb_array'")
        image = Image.fromarray(np.asarray(frame, dtype=np.uint8))
        scale = self.max_side / max(image.size)
        if scale < 1:
            size = (max(1, round(image.width * scale)), max(1, round(image.height * scale)))
            image = image.resize(size, Image.Resampling.LANCZOS)
        return np.asarray(image)

    def save(self) -> Path:
        import imageio.v3 as iio

        self.path.parent.mkdir(parents=True, exist_ok=True)
        step = max(1, int(np.ceil(len(self.frames) / self.max_frames)))
        frames = self.frames[::step]
        ms = max(MIN_FRAME_MS, round(1000 * self.frame_s * self.stride * step))
        iio.imwrite(self.path, np.stack(frames), extension=".gif", duration=ms, loop=0)
        return self.path
