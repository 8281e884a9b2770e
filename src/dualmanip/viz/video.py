"""Episode videos: both cameras side by side, written as MP4 (ffmpeg from imageio-ffmpeg) or GIF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from dualmanip.errors import ConfigError
from dualmanip.types import CameraFrame


def tile_frames(frames: dict[str, CameraFrame], caption: str = "") -> np.ndarray:
    """RGB images of the cameras side by side with a caption strip; (H, W, 3) uint8, even sizes."""
    img = np.concatenate(
        [f.rgb if f.rgb is not None else np.zeros((*f.depth_m.shape, 3), np.uint8) for f in frames.values()], axis=1
    )
    pil = Image.fromarray(img)
    if caption:
        draw = ImageDraw.Draw(pil)
        draw.rectangle([0, 0, pil.width, 14], fill=(0, 0, 0))
        draw.text((4, 1), caption, fill=(255, 255, 255))
    out = np.asarray(pil)
    h, w = out.shape[0] // 2 * 2, out.shape[1] // 2 * 2  # H.264 wants even sizes
    return np.ascontiguousarray(out[:h, :w])


class VideoWriter:
    """Collects frames and writes them on :meth:`close`; the suffix picks the format (.mp4 / .gif)."""

    def __init__(self, path: Path, fps: float) -> None:
        if path.suffix.lower() not in (".mp4", ".gif"):
            raise ConfigError(f"video path must end in .mp4 or .gif, got {path.name!r}")
        self.path, self.fps = path, fps
        self.frames: list[np.ndarray] = []

    def add(self, image: np.ndarray) -> None:
        self.frames.append(image)

    def close(self) -> Path:
        import imageio.v2 as imageio

        if not self.frames:
            raise ConfigError("no frames to write")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            imgs = [Image.fromarray(f) for f in self.frames]
            imgs[0].save(self.path, save_all=True, append_images=imgs[1:], duration=int(1000 / self.fps), loop=0)
        else:
            with imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7, macro_block_size=2) as w:
                for f in self.frames:
                    w.append_data(f)  # type: ignore[attr-defined,unused-ignore]  # imageio stub: __enter__ returns the base class
        return self.path
