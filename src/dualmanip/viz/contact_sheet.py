"""A contact sheet of camera frames: one row per camera, columns RGB | depth | segmentation."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from dualmanip.types import CameraFrame


def colorize_depth(depth_m: np.ndarray) -> np.ndarray:
    """Near = bright, far = dark, invalid (0) = black; (H, W) → (H, W, 3) uint8."""
    valid = depth_m > 0
    out = np.zeros((*depth_m.shape, 3), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth_m[valid], [1, 99])
        s = 1.0 - np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
        ramp = np.stack([0.25 + 0.75 * s, 0.1 + 0.8 * s**1.5, 0.6 * (1 - s) + 0.2], axis=-1)
        out[valid] = (255 * ramp[valid]).astype(np.uint8)
    return out


def colorize_ids(ids: np.ndarray) -> np.ndarray:
    """A stable pseudo-random colour per id, black for -1."""
    golden = (np.abs(ids.astype(np.int64)) * 2654435761) % (2**32)
    rgb = np.stack([(golden >> s) & 0xFF for s in (0, 8, 16)], axis=-1).astype(np.uint8)
    rgb[ids < 0] = 0
    return rgb


def contact_sheet(frames: Mapping[str, CameraFrame]) -> Image.Image:
    rows = []
    for name, f in frames.items():
        rgb = f.rgb if f.rgb is not None else np.zeros((*f.depth_m.shape, 3), np.uint8)
        ids = f.segmentation if f.segmentation is not None else np.full(f.depth_m.shape, -1, np.int32)
        tiles = [rgb, colorize_depth(f.depth_m), colorize_ids(ids)]
        row = Image.fromarray(np.concatenate(tiles, axis=1))
        ImageDraw.Draw(row).text((6, 4), f"{name}  RGB | depth | segmentation", fill=(255, 255, 255))
        rows.append(row)
    width = max(r.width for r in rows)
    sheet = Image.new("RGB", (width, sum(r.height for r in rows)))
    y = 0
    for r in rows:
        sheet.paste(r, (0, y))
        y += r.height
    return sheet


def save_contact_sheet(frames: Mapping[str, CameraFrame], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    contact_sheet(frames).save(path)
    return path
