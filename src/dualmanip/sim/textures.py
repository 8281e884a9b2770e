"""Cube textures drawn in memory, for appearance MuJoCo's builtin textures cannot give.

A cube texture on a primitive geom is looked up by direction in the geom's own frame, so a face of the cube
paints one side of the geom: on a capsule along its local z, the ``R`` face (+x) covers the middle of the
cylinder's +x side, and a strip across that face's rows a narrow stripe along the capsule's axis
(``snake-placement`` draws the snake's dorsal stripes so). The image is one PNG in MuJoCo's ``gridsize="3 4"``
layout (:data:`GRID_LAYOUT`), passed to the model compiler as an in-memory asset (``SceneExtras.files``):
nothing is read from or written to disk.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dualmanip.errors import ConfigError

GRID_LAYOUT = ".U..LFRB.D.."  # MuJoCo's cube faces: Right/Left = ±x, Up/Down = ±y, Front/Back = ±z (local)
FACES = frozenset("RLUDFB")

RGB = tuple[float, float, float]


def cube_texture_png(
    base_rgb: RGB,
    stripes: Mapping[str, tuple[RGB, float]] | None = None,
    *,
    size_px: int = 64,
    mark_rgb: RGB | None = None,
    mark_fraction: float = 0.0,
    seed: int = 0,
) -> bytes:
    """PNG bytes of a cube texture: every face ``base_rgb``, but for a centred strip of rows on each face named in
    ``stripes`` (``{"R": (rgb, width)}``, ``width`` the strip's share of the face, 1 = the whole face), with a
    seeded ``mark_fraction`` of pixels ``mark_rgb`` (a fabric-like speckle, as MuJoCo's ``mark="random"``).
    Colours are RGB in 0-1."""
    import cv2

    stripes = dict(stripes or {})
    unknown = set(stripes) - FACES
    if unknown:
        raise ConfigError(f"unknown cube face(s) {sorted(unknown)}: faces are {''.join(sorted(FACES))}")
    if not all(0.0 < w <= 1.0 for _, w in stripes.values()):
        raise ConfigError(f"a stripe's width is a share of its face, in (0, 1]: got {stripes}")
    if not 0.0 <= mark_fraction <= 1.0:
        raise ConfigError(f"mark_fraction must be in [0, 1], got {mark_fraction}")
    rng = np.random.default_rng(seed)
    grid = np.zeros((3 * size_px, 4 * size_px, 3))
    for k, face in enumerate(GRID_LAYOUT):
        if face == ".":
            continue
        tile = np.broadcast_to(np.asarray(base_rgb, float), (size_px, size_px, 3)).copy()
        if face in stripes:
            rgb, width = stripes[face]
            lo = int(round(size_px * (1 - width) / 2))
            tile[lo : size_px - lo] = rgb
        if mark_rgb is not None and mark_fraction > 0:
            tile[rng.random((size_px, size_px)) < mark_fraction] = mark_rgb
        r, c = divmod(k, 4)
        grid[r * size_px : (r + 1) * size_px, c * size_px : (c + 1) * size_px] = tile
    bgr = cv2.cvtColor(np.round(255 * np.clip(grid, 0, 1)).astype(np.uint8), cv2.COLOR_RGB2BGR)
    ok, png = cv2.imencode(".png", bgr)
    if not ok:  # pragma: no cover - OpenCV's PNG encoder fails only on exhausted memory
        raise RuntimeError("OpenCV could not encode the cube texture")
    return png.tobytes()
