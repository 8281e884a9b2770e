"""Simulated clock, loop rates and latency-in-the-loop delivery."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.runtime.clock import (
    Latency,
    LatencyScheduler,
    Rates,
    SimClock,
    latest,
    measure_wall,
    to_ns,
)

EPS_S = 1e-6  # well above the 1 ns comparison grid, well below any control step

# ---------------------------------------------------------------- Rates


def test_rates_defaults() -> None:
    r = Rates()
    assert r.physics_steps_per_control == 5
    assert r.control_dt_s == pytest.approx(0.01)
    assert r.camera_dt_s == pytest.approx(1 / 15)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"physics_dt_s": 0.0},
        {"physics_dt_s": -0.002},
        {"physics_dt_s": math.nan},
        {"control_hz": 0.0},
        {"camera_hz": -15.0},
        {"camera_hz": math.inf},
        {"control_hz": 30.0},  # 33.3 ms is not a whole number of 2 ms steps
        {"control_hz": 1000.0},  # faster than physics
        {"camera_hz": 1000.0},
    ],
)
def test_rates_rejects_bad_config(kwargs: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        Rates(**kwargs)


def test_rates_accepts_whole_multiples() -> None:
    assert Rates(physics_dt_s=0.001, control_hz=50.0).physics_steps_per_control == 20
    assert Rates(physics_dt_s=0.002, control_hz=500.0).physics_steps_per_control == 1


# ---------------------------------------------------------------- SimClock


def test_clock_never_goes_backwards() -> None:
    clock = SimClock()
    clock.advance(0.5)
    assert clock.now_s == 0.5
    with pytest.raises(InvalidInputError):
        clock.advance(-0.1)
    with pytest.raises(InvalidInputError):
        clock.sync(0.4)
    with pytest.raises(InvalidInputError):
        clock.sync(math.nan)
    assert clock.now_s == 0.5  # failed calls change nothing
    assert clock.sync(0.75) == 0.75
    clock.reset()
    assert clock.now_s == 0.0


def test_clock_has_no_accumulated_drift() -> None:
    clock, t = SimClock(), 0.0
    for _ in range(5000):
        clock.advance(0.002)
        t += 0.002  # what a naive float accumulator would hold
    assert clock.now_s == 10.0
    assert t != 10.0  # the drift the clock avoids
    assert clock.sync(t) == 10.0  # MuJoCo's accumulated data.time snaps to the grid


def test_due_fires_exactly_camera_hz_per_second_over_10_s() -> None:
    rates, clock = Rates(), SimClock()
    last: float | None = None
    fired: list[float] = []
    for _ in range(round(10.0 / rates.physics_dt_s)):
        if clock.due(rates.camera_dt_s, last):
            last = clock.now_s
            fired.append(last)
        clock.advance(rates.physics_dt_s)
    per_second = [sum(1 for t in fired if k <= t < k + 1) for k in range(10)]
    assert per_second == [15] * 10
    # Each frame is the first physics step at or after its slot start k/15 s.
    for k, t in enumerate(fired):
        assert k / 15 <= t + 1e-12 < k / 15 + rates.physics_dt_s


def test_due_once_per_slot_and_first_call_fires() -> None:
    clock = SimClock(1.0)
    assert clock.due(0.1, None)
    assert not clock.due(0.1, 1.0)
    clock.advance(0.099)
    assert not clock.due(0.1, 1.0)
    clock.advance(0.001)
    assert clock.due(0.1, 1.0)


# ---------------------------------------------------------------- Latency


def test_latency_constructors_and_validation() -> None:
    d = Latency.declared(6.376, "gpt")
    assert (d.latency_s, d.kind, d.label) == (6.376, "declared", "gpt")
    assert Latency.measured(0.1).kind == "measured"
    for bad in (-0.001, math.nan, math.inf):
        with pytest.raises(InvalidInputError):
            Latency.declared(bad, "x")


def test_measure_wall_of_a_20_ms_sleep() -> None:
    def slow(x: int, *, y: int) -> int:
        time.sleep(0.02)
        return x + y

    result, lat = measure_wall(slow, 1, y=2)
    assert result == 3
    assert lat.kind == "measured"
    assert lat.latency_s >= 0.02
    assert "slow" in lat.label


# ---------------------------------------------------------------- LatencyScheduler


def test_delivery_exactly_at_ready_time_not_before() -> None:
    sched: LatencyScheduler[str] = LatencyScheduler()
    ticket = sched.submit("plan", 1.0, Latency.declared(6.376, "gpt"))
    ready = 1.0 + 6.376
    assert ticket.ready_time_s == ready
    assert sched.next_ready_s == ready
    assert sched.poll(ready - EPS_S) == []
    assert sched.pending == 1
    (d,) = sched.poll(ready)
    assert (d.payload, d.input_time_s, d.ready_time_s, d.ticket) == ("plan", 1.0, ready, ticket)
    assert d.latency.label == "gpt"
    assert sched.pending == 0 and sched.next_ready_s is None
    assert sched.poll(100.0) == []  # delivered exactly once


def test_float_sum_does_not_delay_delivery_by_a_step() -> None:
    sched: LatencyScheduler[int] = LatencyScheduler()
    sched.submit(1, 0.1, 0.2)  # 0.1 + 0.2 == 0.30000000000000004
    clock = SimClock(0.3)
    assert [d.payload for d in sched.poll(clock.now_s)] == [1]


def test_ordering_ties_and_out_of_order_submission() -> None:
    sched: LatencyScheduler[str] = LatencyScheduler()
    sched.submit("slow", 0.0, 5.0)  # ready 5.0
    sched.submit("fast", 1.0, 0.5)  # ready 1.5, submitted later, delivered first
    sched.submit("tie-a", 2.0, 1.0)  # ready 3.0
    sched.submit("tie-b", 1.0, 2.0)  # ready 3.0, same time: submission order
    sched.submit("tie-c", 3.0, 0.0)  # ready 3.0, zero latency
    assert sched.next_ready_s == 1.5
    assert [d.payload for d in sched.poll(2.0)] == ["fast"]
    assert [d.payload for d in sched.poll(4.0)] == ["tie-a", "tie-b", "tie-c"]
    assert sched.pending == 1
    assert [d.payload for d in sched.poll(10.0)] == ["slow"]


def test_poll_returns_all_ready_in_ready_order() -> None:
    sched: LatencyScheduler[int] = LatencyScheduler()
    for i, lat in enumerate([0.3, 0.1, 0.2]):
        sched.submit(i, 0.0, lat)
    out = sched.poll(1.0)
    assert [d.payload for d in out] == [1, 2, 0]
    assert [d.ready_time_s for d in out] == sorted(d.ready_time_s for d in out)


def test_cancel_and_clear() -> None:
    sched: LatencyScheduler[str] = LatencyScheduler()
    a = sched.submit("a", 0.0, 1.0)
    b = sched.submit("b", 0.0, 2.0)
    assert sched.cancel(a)
    assert not sched.cancel(a)  # already cancelled
    assert sched.pending == 1
    assert sched.next_ready_s == 2.0  # skips the cancelled one
    assert [d.payload for d in sched.poll(5.0)] == ["b"]
    assert not sched.cancel(b)  # already delivered
    sched.submit("c", 0.0, 1.0)
    sched.clear()
    assert sched.pending == 0 and sched.next_ready_s is None and sched.poll(5.0) == []


@pytest.mark.parametrize(
    ("input_time_s", "latency"),
    [(math.nan, 1.0), (math.inf, 1.0), (0.0, math.nan), (0.0, -1.0), (0.0, math.inf)],
)
def test_submit_rejects_bad_time_and_latency(input_time_s: float, latency: float) -> None:
    sched: LatencyScheduler[None] = LatencyScheduler()
    with pytest.raises(InvalidInputError):
        sched.submit(None, input_time_s, latency)
    assert sched.pending == 0


def test_poll_rejects_nan() -> None:
    with pytest.raises(InvalidInputError):
        LatencyScheduler[int]().poll(math.nan)


def test_latest_picks_newest_input() -> None:
    sched: LatencyScheduler[str] = LatencyScheduler()
    sched.submit("old", 0.0, 3.0)
    sched.submit("new", 2.0, 0.5)
    sched.submit("mid", 1.0, 0.1)
    d = latest(sched.poll(5.0))
    assert d is not None and d.payload == "new"
    assert latest([]) is None


submissions = st.lists(
    st.tuples(
        st.floats(0.0, 100.0, allow_nan=False),  # input time, s
        st.floats(0.0, 10.0, allow_nan=False),  # latency, s
    ),
    max_size=40,
)
poll_times = st.lists(st.floats(0.0, 120.0, allow_nan=False), max_size=20)


@settings(max_examples=200, deadline=None)
@given(subs=submissions, polls=poll_times)
def test_property_exact_timing_and_exactly_once(subs: list[tuple[float, float]], polls: list[float]) -> None:
    sched: LatencyScheduler[int] = LatencyScheduler()
    for i, (t_in, lat) in enumerate(subs):
        sched.submit(i, t_in, lat)
    seen: list[int] = []
    for now in [*sorted(polls), 1000.0]:
        out = sched.poll(now)
        for d in out:
            assert d.ready_time_s == subs[d.payload][0] + subs[d.payload][1]
            assert to_ns(d.ready_time_s) <= to_ns(now)  # never early
        keys = [(to_ns(d.ready_time_s), d.ticket.id) for d in out]
        assert keys == sorted(keys)
        nxt = sched.next_ready_s
        assert nxt is None or to_ns(nxt) > to_ns(now)  # nothing ready was left behind
        seen += [d.payload for d in out]
    assert sorted(seen) == list(range(len(subs)))
    assert sched.pending == 0
