"""2-D point trackers on a fixed camera's RGB stream (the ReKep-like baseline's keypoint tracking).

A :class:`PointTracker` is stateful: :meth:`~PointTracker.start` with the first image and the query
pixels, then :meth:`~PointTracker.track` once per new image. Pixels are (u, v) = (column, row), float,
in the image's own coordinates (centre of the top-left pixel at (0, 0), as in
:mod:`dualmanip.sim.cameras`).

* :class:`LucasKanadeTracker` (embedded default): pyramidal Lucas–Kanade (OpenCV) frame to frame, with a
  forward–backward consistency check; a point that fails it is reported lost until re-seeded.
* :class:`CoTracker3Tracker`: the paper's tracker (CoTracker3, online mode) when its package and weights
  are installed; otherwise constructing it raises :class:`~dualmanip.errors.ConfigError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.types import FloatArray


class TrackResult(NamedTuple):
    points_px: FloatArray  # (K, 2) (u, v); rows of lost points keep their last position
    ok: NDArray[np.bool_]  # (K,) tracked reliably into this image


class PointTracker(Protocol):
    @property
    def name(self) -> str: ...

    def start(self, rgb: NDArray[np.uint8], points_px: FloatArray) -> None:
        """Begin tracking ``points_px`` (K, 2) located in ``rgb`` (H, W, 3)."""
        ...

    def track(self, rgb: NDArray[np.uint8]) -> TrackResult:
        """The points' positions in the next image ``rgb``."""
        ...

    def reseed(self, index: NDArray[np.intp], points_px: FloatArray) -> None:
        """Restart points ``index`` at ``points_px`` (len(index), 2) in the last image tracked."""
        ...

    def drop(self, index: NDArray[np.intp]) -> None:
        """Stop tracking points ``index`` (reported lost until re-seeded)."""
        ...


def _check_points(points_px: FloatArray) -> FloatArray:
    p = np.asarray(points_px, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
        raise InvalidInputError(f"points_px must be a finite (K, 2) array of (u, v) pixels, got shape {p.shape}")
    return p


def _gray(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    if rgb is None or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InvalidInputError(
            f"the point tracker needs an (H, W, 3) RGB image, got {None if rgb is None else rgb.shape}"
        )
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY), np.uint8)


@dataclass(frozen=True)
class LKConfig:
    window_px: int = 11  # small: the tracked objects span only a few dozen pixels in the fixed camera
    pyramid_levels: int = 3
    max_iterations: int = 30
    epsilon_px: float = 0.01
    fb_max_px: float = 1.0  # forward–backward round-trip error above this: lost
    min_eigen: float = 1e-4  # OpenCV's minimum spatial-gradient eigenvalue (textureless windows are lost)


class LucasKanadeTracker:
    """Pyramidal Lucas–Kanade with a forward–backward check (``cv2.calcOpticalFlowPyrLK``)."""

    def __init__(self, config: LKConfig = LKConfig()) -> None:
        self.config = config
        self._prev: NDArray[np.uint8] | None = None
        self._pts: FloatArray = np.zeros((0, 2))
        self._ok: NDArray[np.bool_] = np.zeros(0, bool)

    @property
    def name(self) -> str:
        return "lucas-kanade"

    def start(self, rgb: NDArray[np.uint8], points_px: FloatArray) -> None:
        self._prev = _gray(rgb)
        self._pts = _check_points(points_px).copy()
        self._ok = np.ones(len(self._pts), bool)

    def reseed(self, index: NDArray[np.intp], points_px: FloatArray) -> None:
        idx = np.asarray(index, dtype=np.intp)
        self._pts[idx] = _check_points(points_px)
        self._ok[idx] = True

    def drop(self, index: NDArray[np.intp]) -> None:
        self._ok[np.asarray(index, dtype=np.intp)] = False

    def track(self, rgb: NDArray[np.uint8]) -> TrackResult:
        import cv2

        if self._prev is None:
            raise InvalidInputError("call start() before track()")
        cur = _gray(rgb)
        if cur.shape != self._prev.shape:
            raise InvalidInputError(f"image size changed from {self._prev.shape} to {cur.shape}")
        live = np.flatnonzero(self._ok)
        if len(live):
            c = self.config
            win, crit = (
                (c.window_px, c.window_px),
                (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, c.max_iterations, c.epsilon_px),
            )

            def flow(
                a: NDArray[np.uint8], b: NDArray[np.uint8], p: NDArray[np.float32]
            ) -> tuple[np.ndarray, np.ndarray]:
                q, st, _ = cv2.calcOpticalFlowPyrLK(
                    a, b, p, None, winSize=win, maxLevel=c.pyramid_levels, criteria=crit, minEigThreshold=c.min_eigen
                )
                return np.asarray(q, np.float32), np.asarray(st).ravel() == 1

            p0 = self._pts[live].astype(np.float32).reshape(-1, 1, 2)
            p1, st1 = flow(self._prev, cur, p0)
            p0r, st2 = flow(cur, self._prev, p1)  # forward–backward: a good track comes back to where it began
            fb = np.linalg.norm((p0r - p0).reshape(-1, 2), axis=1)
            h, w = cur.shape
            p1 = p1.reshape(-1, 2).astype(np.float64)
            inside = (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
            good = st1 & st2 & (fb < c.fb_max_px) & inside
            self._pts[live[good]] = p1[good]
            self._ok[live[~good]] = False
        self._prev = cur
        return TrackResult(self._pts.copy(), self._ok.copy())


class CoTracker3Tracker:
    """CoTracker3 (online) behind the same interface; needs the ``cotracker`` package and its weights.

    Frames are buffered and the model runs every ``step`` frames on the last ``2·step`` (its sliding
    window), so positions lag by up to ``step - 1`` frames between runs — CoTracker's own online latency.
    """

    def __init__(self, checkpoint: str | Path | None = None, *, device: str = "cpu") -> None:
        path = Path(checkpoint) if checkpoint is not None else Path.home() / ".cache/cotracker/scaled_online.pth"
        if not path.is_file():
            raise ConfigError(
                f"CoTracker3 weights not found at {path}; download scaled_online.pth from the CoTracker3 release "
                "and pass its path, or use the embedded 'lucas-kanade' tracker"
            )
        try:
            from cotracker.predictor import CoTrackerOnlinePredictor
        except ImportError as exc:
            raise ConfigError(
                "CoTracker3 needs the 'cotracker' package (pip install git+https://github.com/facebookresearch/"
                "co-tracker); or use the embedded 'lucas-kanade' tracker"
            ) from exc
        import torch

        self._torch = torch
        self._device = device
        self._model = CoTrackerOnlinePredictor(checkpoint=str(path)).to(device)
        self._frames: list[NDArray[np.uint8]] = []
        self._queries: FloatArray = np.zeros((0, 2))
        self._pts: FloatArray = np.zeros((0, 2))
        self._ok: NDArray[np.bool_] = np.zeros(0, bool)

    @property
    def name(self) -> str:
        return "cotracker3"

    def start(self, rgb: NDArray[np.uint8], points_px: FloatArray) -> None:
        self._queries = _check_points(points_px).copy()
        self._pts, self._ok = self._queries.copy(), np.ones(len(self._queries), bool)
        self._dropped = np.zeros(len(self._queries), bool)
        self._frames = [np.asarray(rgb, np.uint8)]
        self._first = True

    def reseed(self, index: NDArray[np.intp], points_px: FloatArray) -> None:
        # CoTracker's queries are fixed per window: restart the window at the last frame with the new points.
        self._pts[np.asarray(index, np.intp)] = _check_points(points_px)
        self.start(self._frames[-1], self._pts)

    def drop(self, index: NDArray[np.intp]) -> None:
        self._dropped[np.asarray(index, dtype=np.intp)] = True  # CoTracker tracks on; ignored until re-seeded

    def track(self, rgb: NDArray[np.uint8]) -> TrackResult:
        torch, step = self._torch, int(self._model.step)
        self._frames.append(np.asarray(rgb, np.uint8))
        self._frames = self._frames[-2 * step :]
        if len(self._frames) % step == 0 or self._first:
            video = torch.from_numpy(np.stack(self._frames)).permute(0, 3, 1, 2)[None].float().to(self._device)
            if self._first:
                q = np.concatenate([np.zeros((len(self._queries), 1)), self._queries], axis=1)
                self._model(video_chunk=video, is_first_step=True, queries=torch.from_numpy(q)[None].float())
                self._first = False
            tracks, vis = self._model(video_chunk=video)
            if tracks is not None:
                self._pts = tracks[0, -1].cpu().numpy().astype(np.float64)
                self._ok = vis[0, -1].cpu().numpy().astype(bool).reshape(-1)
        return TrackResult(self._pts.copy(), self._ok & ~self._dropped)


TRACKERS = {"lucas-kanade": LucasKanadeTracker, "cotracker3": CoTracker3Tracker}


def get_tracker(name: str, **kwargs: object) -> PointTracker:
    from dualmanip.errors import UnknownNameError

    if name not in TRACKERS:
        raise UnknownNameError("point tracker", name, TRACKERS)
    return TRACKERS[name](**kwargs)
