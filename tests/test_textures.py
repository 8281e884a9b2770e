"""sim.textures: the in-memory cube textures (the snake's dorsal stripe)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dualmanip.errors import ConfigError
from dualmanip.sim.textures import GRID_LAYOUT, cube_texture_png


def _faces(png: bytes, n: int) -> dict[str, np.ndarray]:
    img = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert img.shape == (3 * n, 4 * n, 3)
    return {
        f: img[(k // 4) * n : (k // 4 + 1) * n, (k % 4) * n : (k % 4 + 1) * n]
        for k, f in enumerate(GRID_LAYOUT)
        if f != "."
    }


def test_a_stripe_is_a_centred_strip_of_rows_on_its_face_only() -> None:
    png = cube_texture_png((0.2, 0.6, 0.15), {"R": ((0.55, 0.14, 0.1), 1 / 3)}, size_px=30)
    faces = _faces(png, 30)
    base, stripe = np.array([51, 153, 38]), np.array([140, 36, 26])
    assert sorted(faces) == sorted("RLUDFB")
    for f, tile in faces.items():
        rows = np.all(tile == stripe, axis=(1, 2))
        if f == "R":
            assert rows[10:20].all() and not rows[:10].any() and not rows[20:].any()
            assert np.all(tile[:10] == base) and np.all(tile[20:] == base)
        else:
            assert np.all(tile == base)


def test_marks_are_seeded_and_take_their_share() -> None:
    kw = {"size_px": 64, "mark_rgb": (0.0, 0.0, 1.0), "mark_fraction": 0.25}
    a = cube_texture_png((1.0, 1.0, 1.0), seed=3, **kw)  # type: ignore[arg-type]
    assert a == cube_texture_png((1.0, 1.0, 1.0), seed=3, **kw)  # type: ignore[arg-type]
    assert a != cube_texture_png((1.0, 1.0, 1.0), seed=4, **kw)  # type: ignore[arg-type]
    share = np.mean([np.mean(np.all(t == [0, 0, 255], axis=2)) for t in _faces(a, 64).values()])
    assert 0.2 < share < 0.3


@pytest.mark.parametrize(
    ("stripes", "mark_fraction"),
    [({"X": ((1.0, 0.0, 0.0), 0.5)}, 0.0), ({"R": ((1.0, 0.0, 0.0), 0.0)}, 0.0), ({}, 1.5)],
)
def test_bad_arguments_are_refused(stripes: dict, mark_fraction: float) -> None:
    with pytest.raises(ConfigError):
        cube_texture_png((1.0, 1.0, 1.0), stripes, mark_fraction=mark_fraction)
