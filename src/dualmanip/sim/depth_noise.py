"""A seeded stereo-camera depth error model: range-squared noise, occlusion shadows, holes, range limits.

Rendered depth is exact; a real stereo RGB-D camera (here a ZED 2i: 120 mm baseline, 0.3–20 m range)
is not. :class:`StereoDepthNoise` turns an exact (H, W) z-depth image in metres into a plausible
measurement, in this order:

1. **Occlusion shadows** (``edge_dropout``): depth is reported in the left camera; a pixel whose surface
   point is hidden from the right camera (displaced by ``baseline_m`` along camera +x) by a nearer
   surface cannot be matched and becomes 0. This is the band left of every foreground object.
2. **Mixed pixels** (``edge_dropout``): pixels next to a depth jump larger than ``edge_jump_rel`` of
   their depth straddle two surfaces; block matching returns neither, so they become 0.
3. **Matching noise**: Gaussian with ``sigma_z = z**2 * disparity_sigma_px / (fx * baseline_m)``, the
   first-order propagation of a sub-pixel disparity error. Per pixel and independent — a
   simplification: real stereo noise is spatially correlated over the matching window.
4. **Holes**: a fraction ``dropout_prob`` of pixels drop to 0 at random (textureless or specular spots).
5. **Range**: measured depths outside ``[min_range_m, max_range_m]`` become 0.

Defaults. ``disparity_sigma_px`` is in pixels of the image being noised. At this project's 320x240
renders with a 55 deg vertical field of view (fx ≈ 230 px), 0.1 px gives sigma_z ≈ 0.9 / 3.6 / 14 mm at
0.5 / 1 / 2 m — 0.2–0.7 % of range, inside the ZED 2i's stated "< 1 % up to 3 m". 0.5 % random holes
and a 4 % jump threshold give the sparse speckle and silhouette gaps seen in ZED NEURAL-mode depth. The
0.3 m minimum range matters for the wrist camera: a gripper about to grasp sees no depth close up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import InvalidInputError

# Disparities within this many pixels count as the same right-image column (float rounding only).
_OCCLUSION_TOL_PX = 1e-3


@dataclass(frozen=True)
class NoiseDraws:
    """One image's random numbers: per pixel a standard normal (matching noise) and a uniform (holes),
    each None when the model has no such term."""

    normal: NDArray[np.float64] | None
    uniform: NDArray[np.float64] | None

    @property
    def shape(self) -> tuple[int, ...] | None:
        a = self.normal if self.normal is not None else self.uniform
        return None if a is None else a.shape


@dataclass(frozen=True)
class StereoDepthNoise:
    """Stereo depth error model; see the module docstring. Lengths in metres, disparities in pixels."""

    baseline_m: float = 0.12
    disparity_sigma_px: float = 0.1
    dropout_prob: float = 0.005
    edge_dropout: bool = True
    edge_jump_rel: float = 0.04
    min_range_m: float = 0.3
    max_range_m: float = 20.0

    def __post_init__(self) -> None:
        if self.baseline_m <= 0 or self.disparity_sigma_px < 0 or self.edge_jump_rel <= 0:
            raise InvalidInputError(f"StereoDepthNoise needs baseline_m > 0, sigma >= 0, jump > 0: {self}")
        if not 0.0 <= self.dropout_prob <= 1.0 or not 0.0 <= self.min_range_m < self.max_range_m:
            raise InvalidInputError(f"StereoDepthNoise needs 0 <= dropout_prob <= 1, min < max range: {self}")

    @classmethod
    def off(cls) -> StereoDepthNoise:
        """A model that changes nothing: :meth:`apply` returns a float32 copy of valid input."""
        return cls(dropout_prob=0.0, disparity_sigma_px=0.0, edge_dropout=False, min_range_m=0.0, max_range_m=np.inf)

    def sigma_z_m(self, depth_m: NDArray[np.floating] | float, fx: float) -> NDArray[np.float64]:
        """Standard deviation of the matching noise at ``depth_m`` for focal length ``fx`` (pixels)."""
        z = np.asarray(depth_m, dtype=np.float64)
        return z * z * (self.disparity_sigma_px / (fx * self.baseline_m))

    def draw(self, shape: tuple[int, int], rng: np.random.Generator) -> NoiseDraws:
        """The random numbers :meth:`apply` takes from ``rng`` for an image of ``shape``, in its order: they
        depend on the shape only, so a frame can draw them when captured and apply them when read."""
        normal = rng.standard_normal(shape) if self.disparity_sigma_px > 0 else None
        uniform = rng.random(shape) if self.dropout_prob > 0 else None
        return NoiseDraws(normal, uniform)

    def apply(
        self,
        depth_m: NDArray[np.floating],
        fx: float,
        rng: np.random.Generator | None = None,
        *,
        draws: NoiseDraws | None = None,
    ) -> NDArray[np.float32]:
        """Noisy copy of an (H, W) z-depth image in metres (0 = invalid); ``fx`` in pixels.

        Deterministic given the state of ``rng`` (or the ``draws`` :meth:`draw` took from it); the input
        is not modified.
        """
        z = np.asarray(depth_m, dtype=np.float64)
        if z.ndim != 2:
            raise InvalidInputError(f"depth_m must be (H, W), got shape {z.shape}")
        if not np.isfinite(fx) or fx <= 0:
            raise InvalidInputError(f"fx must be a positive number of pixels, got {fx}")
        if draws is None:
            if rng is None:
                raise InvalidInputError("StereoDepthNoise.apply needs an rng or the draws taken from one")
            draws = self.draw((z.shape[0], z.shape[1]), rng)
        elif draws.shape not in (None, z.shape):
            raise InvalidInputError(f"noise draws of shape {draws.shape} for a depth image of shape {z.shape}")
        valid = np.isfinite(z) & (z > 0)
        z = np.where(valid, z, 0.0)
        if self.edge_dropout:
            valid &= ~self._occluded_in_right(z, fx) & ~self._at_depth_jump(z)
        if draws.normal is not None:
            z = z + draws.normal * self.sigma_z_m(z, fx)
        if draws.uniform is not None:
            valid &= draws.uniform >= self.dropout_prob
        valid &= (z >= self.min_range_m) & (z <= self.max_range_m) & (z > 0)
        return np.where(valid, z, 0.0).astype(np.float32)

    def _occluded_in_right(self, z: NDArray[np.float64], fx: float) -> NDArray[np.bool_]:
        """Pixels whose surface point a nearer surface hides from the right camera.

        Left pixel ``u`` with disparity ``d`` lands on right column ``r = u - d``. It stays visible only if
        no pixel further right lands on a column at or left of ``r`` — i.e. ``r`` is below the running
        minimum of ``r`` taken from the right edge. Invalid pixels (z = 0) have d = 0 and hide nothing.
        """
        with np.errstate(divide="ignore"):
            disparity_px = np.where(z > 0, fx * self.baseline_m / np.where(z > 0, z, 1.0), 0.0)
        r = np.arange(z.shape[1], dtype=np.float64)[None, :] - disparity_px
        min_right = np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1]
        min_strictly_right = np.concatenate([min_right[:, 1:], np.full((z.shape[0], 1), np.inf)], axis=1)
        return r > min_strictly_right + _OCCLUSION_TOL_PX

    def _at_depth_jump(self, z: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Pixels with a valid 4-neighbour whose depth differs by over ``edge_jump_rel`` of the nearer one."""
        out = np.zeros(z.shape, dtype=bool)
        for axis in (0, 1):
            a = z[:-1, :] if axis == 0 else z[:, :-1]
            b = z[1:, :] if axis == 0 else z[:, 1:]
            jump = (a > 0) & (b > 0) & (np.abs(a - b) > self.edge_jump_rel * np.minimum(a, b))
            if axis == 0:
                out[:-1, :] |= jump
                out[1:, :] |= jump
            else:
                out[:, :-1] |= jump
                out[:, 1:] |= jump
        return out


__all__ = ["NoiseDraws", "StereoDepthNoise"]
