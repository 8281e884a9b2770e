"""Simulated time, loop rates and latency in the loop.

Simulated time runs on while a method thinks: an output computed from the frame taken at ``input_time_s``
reaches the robot only at ``input_time_s + latency_s`` of *simulated* time. The latency is either the
measured wall-clock time of local computation (:func:`measure_wall`) or a declared figure for a model call
(e.g. 6.376 s for a GPT call). :class:`LatencyScheduler` holds outputs until then.

All time comparisons are made on a whole-nanosecond grid (:func:`to_ns`), so sums such as ``0.1 + 0.2``
and MuJoCo's accumulated ``data.time`` neither deliver a step late nor make a rate-limited event drift.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from fractions import Fraction
from typing import Generic, Literal, ParamSpec, TypeVar

from dualmanip.errors import ConfigError, InvalidInputError

T = TypeVar("T")
P = ParamSpec("P")
R = TypeVar("R")

NS_PER_S = 1_000_000_000


def to_ns(time_s: float, name: str = "time_s") -> int:
    """Seconds → whole nanoseconds (rounded); raises :class:`InvalidInputError` on NaN or inf."""
    if not math.isfinite(time_s):
        raise InvalidInputError(f"{name} must be a finite number of seconds, got {time_s!r}")
    return round(time_s * NS_PER_S)


@dataclass(frozen=True)
class Rates:
    """Loop rates of the simulation. Physics step in seconds, control and camera rates in hertz.

    The control period must be a whole number of physics steps, so a control step always ends on a physics
    step; camera frames are taken on the first physics or control step at or after each camera period.
    """

    physics_dt_s: float = 0.002
    control_hz: float = 100.0
    camera_hz: float = 15.0

    def __post_init__(self) -> None:
        for name in ("physics_dt_s", "control_hz", "camera_hz"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"Rates.{name} must be a positive finite number, got {value!r}")
        n = round(self.control_dt_s / self.physics_dt_s)
        if n < 1 or abs(n * self.physics_dt_s - self.control_dt_s) > 1e-9:
            raise ConfigError(
                f"control period 1/{self.control_hz} Hz = {self.control_dt_s} s is not a whole multiple of "
                f"physics_dt_s = {self.physics_dt_s} s; choose control_hz = 1/(k·physics_dt_s)"
            )
        if self.camera_hz > 1.0 / self.physics_dt_s:
            raise ConfigError(
                f"camera_hz = {self.camera_hz} exceeds the physics rate {1.0 / self.physics_dt_s} Hz; "
                "frames cannot be taken more often than the world changes"
            )

    @property
    def physics_steps_per_control(self) -> int:
        """Physics steps per control step (≥ 1)."""
        return round(self.control_dt_s / self.physics_dt_s)

    @property
    def control_dt_s(self) -> float:
        """Control period in seconds."""
        return 1.0 / self.control_hz

    @property
    def camera_dt_s(self) -> float:
        """Camera frame period in seconds."""
        return 1.0 / self.camera_hz


@functools.lru_cache(maxsize=64)
def _period_ns(period_s: float) -> Fraction:
    """A period as an exact rational number of nanoseconds; 1/15 s stays exactly 1/15 s."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise InvalidInputError(f"period_s must be a positive finite number of seconds, got {period_s!r}")
    return Fraction(period_s).limit_denominator(NS_PER_S) * NS_PER_S


class SimClock:
    """Simulated time in seconds, kept as whole nanoseconds so repeated steps do not accumulate error.

    Advance it explicitly (:meth:`advance`) or copy MuJoCo's ``data.time`` into it (:meth:`sync`); it never
    goes backwards except through :meth:`reset` (a new episode).
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_ns = self._check_start(start_s)

    @staticmethod
    def _check_start(start_s: float) -> int:
        ns = to_ns(start_s, "start_s")
        if ns < 0:
            raise InvalidInputError(f"simulated time cannot be negative, got {start_s!r} s")
        return ns

    @property
    def now_s(self) -> float:
        """Current simulated time in seconds."""
        return self._now_ns / NS_PER_S

    def advance(self, dt_s: float) -> float:
        """Move time on by ``dt_s`` seconds (≥ 0); returns the new :attr:`now_s`."""
        dt_ns = to_ns(dt_s, "dt_s")
        if dt_ns < 0:
            raise InvalidInputError(f"simulated time never goes backwards: advance({dt_s!r}) is negative")
        self._now_ns += dt_ns
        return self.now_s

    def sync(self, time_s: float) -> float:
        """Set time from the simulator (e.g. MuJoCo ``data.time``, seconds); returns :attr:`now_s`."""
        ns = to_ns(time_s)
        if ns < self._now_ns:
            raise InvalidInputError(
                f"simulated time never goes backwards: sync({time_s!r}) < now {self.now_s!r} s; "
                "call reset() when the simulation is reset"
            )
        self._now_ns = ns
        return self.now_s

    def reset(self, start_s: float = 0.0) -> None:
        """Start a new episode at ``start_s`` seconds (the only way time may go back)."""
        self._now_ns = self._check_start(start_s)

    def tick_index(self, period_s: float, time_s: float | None = None) -> int:
        """Index of the period slot ``[k·period_s, (k+1)·period_s)`` holding ``time_s`` (default: now)."""
        ns = self._now_ns if time_s is None else to_ns(time_s)
        return math.floor(ns / _period_ns(period_s))

    def due(self, period_s: float, last_s: float | None) -> bool:
        """Whether an event run every ``period_s`` seconds, last run at ``last_s`` (None: never), is due.

        It is due when now lies in a later period slot than ``last_s``, so calling this every physics step
        and setting ``last_s = now_s`` on each firing gives exactly one event per period, with no drift
        (15 Hz gives 15 events in every simulated second even though 1/15 s is not a whole number of steps).
        """
        if last_s is None:
            return True
        return self.tick_index(period_s) > self.tick_index(period_s, last_s)


LatencyKind = Literal["declared", "measured"]


@dataclass(frozen=True)
class Latency:
    """How long (simulated seconds) an output takes to reach the robot, and where that figure came from."""

    latency_s: float
    kind: LatencyKind
    label: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise InvalidInputError(f"latency_s must be finite and ≥ 0 s, got {self.latency_s!r}")
        if self.kind not in ("declared", "measured"):
            raise InvalidInputError(f"latency kind must be 'declared' or 'measured', got {self.kind!r}")

    @classmethod
    def declared(cls, seconds: float, label: str = "") -> Latency:
        """A stated latency, e.g. ``Latency.declared(6.376, "gpt")`` for a model call."""
        return cls(float(seconds), "declared", label)

    @classmethod
    def measured(cls, seconds: float, label: str = "") -> Latency:
        """A latency measured as wall-clock time of local computation."""
        return cls(float(seconds), "measured", label)


def measure_wall(fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> tuple[R, Latency]:
    """Call ``fn(*args, **kwargs)``; return its result and its wall-clock duration as a measured latency."""
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    elapsed_s = time.perf_counter() - start
    return result, Latency.measured(elapsed_s, getattr(fn, "__qualname__", repr(fn)))


@dataclass(frozen=True)
class Ticket:
    """Handle of one submission; ``id`` increases with submission order within a scheduler."""

    id: int
    ready_time_s: float


@dataclass(frozen=True)
class Delivery(Generic[T]):
    """An output released to the robot. Times in simulated seconds; ``ready = input + latency``."""

    payload: T
    input_time_s: float
    ready_time_s: float
    latency: Latency
    ticket: Ticket


class LatencyScheduler(Generic[T]):
    """Holds method outputs until ``input_time_s + latency_s`` of simulated time has passed."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, Delivery[T]]] = []  # (ready_ns, ticket id, delivery)
        self._live: set[int] = set()  # ticket ids submitted and neither delivered nor cancelled
        self._ids = itertools.count()

    def submit(self, payload: T, input_time_s: float, latency: Latency | float) -> Ticket:
        """Schedule ``payload`` (computed from the frame at ``input_time_s`` s) for ``input + latency``.

        A bare float latency (seconds) is taken as declared. NaN/inf times and negative latencies raise
        :class:`InvalidInputError`.
        """
        to_ns(input_time_s, "input_time_s")
        if not isinstance(latency, Latency):
            latency = Latency.declared(float(latency))
        ready_time_s = input_time_s + latency.latency_s
        ticket = Ticket(next(self._ids), ready_time_s)
        delivery = Delivery(payload, input_time_s, ready_time_s, latency, ticket)
        heapq.heappush(self._heap, (to_ns(ready_time_s, "ready_time_s"), ticket.id, delivery))
        self._live.add(ticket.id)
        return ticket

    def poll(self, now_s: float) -> list[Delivery[T]]:
        """Remove and return every delivery ready at ``now_s`` s, by ready time, ties by submission."""
        now_ns = to_ns(now_s, "now_s")
        out: list[Delivery[T]] = []
        while self._heap and self._heap[0][0] <= now_ns:
            _, tid, delivery = heapq.heappop(self._heap)
            if tid in self._live:
                self._live.discard(tid)
                out.append(delivery)
        return out

    @property
    def pending(self) -> int:
        """Number of submissions not yet delivered or cancelled."""
        return len(self._live)

    @property
    def next_ready_s(self) -> float | None:
        """Ready time (s) of the next pending delivery, or None when nothing is pending."""
        while self._heap and self._heap[0][1] not in self._live:
            heapq.heappop(self._heap)  # drop cancelled entries lazily
        return self._heap[0][2].ready_time_s if self._heap else None

    def cancel(self, ticket: Ticket) -> bool:
        """Withdraw a pending submission; False if it was already delivered, cancelled or unknown."""
        if ticket.id not in self._live:
            return False
        self._live.discard(ticket.id)
        return True

    def clear(self) -> None:
        """Drop every pending submission (e.g. at the end of an episode)."""
        self._heap.clear()
        self._live.clear()


def latest(deliveries: Iterable[Delivery[T]]) -> Delivery[T] | None:
    """The delivery computed from the newest input (ties: the later submission), or None if empty."""
    return max(deliveries, key=lambda d: (d.input_time_s, d.ticket.id), default=None)
