"""Compute occupancy in simulated time: a worker works on one input at a time.

A method's tracking worker takes a camera frame, works on it for its charged latency, and delivers the
result at ``start + latency``. Frames that arrive meanwhile are not queued behind it: when the worker is
free again it takes the *newest* frame (:meth:`OccupancyWorker.wants`). So a 400 ms update at a 10 Hz
camera gives at most one result every 400 ms, each computed from the newest frame at its start, and a
slow method pays for its slowness in stale inputs as a real robot's would.

Every job is logged as an :class:`AdaptationRecord` (``run --json`` lists them under ``adaptations``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Generic, TypeVar

from dualmanip.errors import InvalidInputError
from dualmanip.runtime.clock import to_ns

T = TypeVar("T")


@dataclass(frozen=True)
class AdaptationRecord:
    """One job of a worker, in simulated seconds.

    ``frame_s``: the time of the frame it worked on; ``start_s``: when the worker took it; ``ready_s``: when
    its verdict reached the robot (``start_s`` + the charged work); ``latency_s``: the adaptation latency
    at the boundary every method shares, from the frame's arrival to the proposed grasp (segmentation,
    cloud fusion and the method's own adaptation; the shared feasibility check is not in it — None when
    the job proposed no grasp); ``outcome``: what came of it (``approved``, ``refused: …``, ``lost: …``,
    ``blind``, …)."""

    frame_s: float
    start_s: float
    ready_s: float
    latency_s: float | None
    outcome: str

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Job(Generic[T]):
    payload: T
    frame_s: float
    start_s: float
    ready_s: float


class OccupancyWorker(Generic[T]):
    """One job at a time; see the module docstring."""

    def __init__(self) -> None:
        self._job: Job[T] | None = None
        self.last_frame_s = -math.inf

    @property
    def busy(self) -> bool:
        return self._job is not None

    def wants(self, frame_s: float) -> bool:
        """Whether the worker is free and ``frame_s`` is newer than the last frame it took."""
        return self._job is None and frame_s > self.last_frame_s

    def skip_to(self, frame_s: float) -> None:
        """Treat every frame up to ``frame_s`` as taken (a new plan anchors on the frame at hand)."""
        self.last_frame_s = max(self.last_frame_s, frame_s)

    def start(self, payload: T, *, frame_s: float, start_s: float, latency_s: float) -> Job[T]:
        """Take the frame at ``frame_s`` (s) at ``start_s``; its ``payload`` is delivered at start + latency."""
        if self._job is not None:
            raise InvalidInputError("the worker is busy: wait for its result before starting another job")
        for name, v in (("frame_s", frame_s), ("start_s", start_s), ("latency_s", latency_s)):
            to_ns(v, name)
        if latency_s < 0 or frame_s > start_s + 1e-9:
            raise InvalidInputError(
                f"a job needs latency ≥ 0 and a frame no newer than its start ({frame_s} > {start_s})"
            )
        self._job = Job(payload, frame_s, start_s, start_s + latency_s)
        self.last_frame_s = frame_s
        return self._job

    def poll(self, now_s: float) -> Job[T] | None:
        """The running job once ``now_s`` has reached its ready time (the worker is then free), else None."""
        job = self._job
        if job is not None and to_ns(now_s, "now_s") >= to_ns(job.ready_s, "ready_s"):
            self._job = None
            return job
        return None

    def cancel(self) -> None:
        """Drop the running job (a re-plan makes its result moot); the worker is free at once."""
        self._job = None
