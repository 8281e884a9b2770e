"""Running slow work (the semantic path) concurrently with the control loop, under latency in the loop.

A job is submitted with the simulated time of its input; it runs in a worker thread while the loop keeps
stepping. Its result is handed back on a poll only when both hold: the thread has finished, and simulated
time has reached ``input_time + latency`` where latency is the declared figure for a model call (e.g.
6.376 s for a GPT call) or, without one, the measured wall-clock time. A result is never early; a slow real
endpoint is never hidden.

Jobs must not touch live simulator state: snapshot what they need (frames, masks) when submitting.

``sequenced=True`` (``--latency modelled``) runs each job to completion when it is submitted, in the
loop's own thread, and hands its result back exactly at ``input_time + latency`` of simulated time: the
job's wall time then never decides *when* its result arrives, so an episode is reproducible. A job with
no declared latency (a real endpoint) is still charged its measured wall time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class JobResult(Generic[T]):
    label: str
    value: T | None
    error: BaseException | None
    input_time_s: float
    ready_time_s: float
    wall_s: float
    declared_s: float | None

    @property
    def latency_s(self) -> float:
        return self.ready_time_s - self.input_time_s


@dataclass
class _Job(Generic[T]):
    label: str
    future: Future[tuple[T | None, BaseException | None, float]]
    input_time_s: float
    declared_s: float | None
    extra_s: float = 0.0


class AsyncWorker(Generic[T]):
    def __init__(self, name: str = "semantic", *, sequenced: bool = False) -> None:
        self.sequenced = sequenced
        self._pool = None if sequenced else ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        self._jobs: list[_Job[T]] = []

    @staticmethod
    def _timed(fn: Callable[[], T]) -> tuple[T | None, BaseException | None, float]:
        t0 = time.perf_counter()
        try:
            return fn(), None, time.perf_counter() - t0
        except BaseException as exc:  # delivered to the caller on poll, never lost in the thread
            return None, exc, time.perf_counter() - t0

    def submit(
        self,
        fn: Callable[[], T],
        *,
        input_time_s: float,
        declared_latency_s: float | None = None,
        extra_latency_s: float = 0.0,
        label: str = "",
    ) -> None:
        """Run ``fn`` for a result due ``declared_latency_s`` (None: its measured wall time) plus
        ``extra_latency_s`` (work already done for it, such as a model call) after ``input_time_s``."""
        if self._pool is None:  # sequenced: run it now; its result waits for its simulated ready time
            fut: Future[tuple[T | None, BaseException | None, float]] = Future()
            fut.set_result(self._timed(fn))
        else:
            fut = self._pool.submit(self._timed, fn)
        self._jobs.append(_Job(label, fut, input_time_s, declared_latency_s, extra_latency_s))

    @property
    def busy(self) -> bool:
        return bool(self._jobs)

    def poll(self, now_s: float) -> list[JobResult[T]]:
        """Results whose thread has finished and whose simulated ready time has come."""
        ready, keep = [], []
        for job in self._jobs:
            if job.future.done():
                value, err, wall = job.future.result()
                latency = (job.declared_s if job.declared_s is not None else wall) + job.extra_s
                ready_t = job.input_time_s + latency
                if now_s >= ready_t - 1e-9:
                    ready.append(JobResult(job.label, value, err, job.input_time_s, ready_t, wall, job.declared_s))
                    continue
            keep.append(job)
        self._jobs = keep
        return ready

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._jobs.clear()
