"""The dual-path runtime: slow semantic work never stalls the loop, and is never delivered early."""

import time

import pytest

from dualmanip.runtime.async_worker import AsyncWorker


def test_slow_job_runs_while_the_loop_keeps_stepping_and_arrives_after_its_wall_time():
    w: AsyncWorker[str] = AsyncWorker()

    def slow() -> str:
        time.sleep(0.4)
        return "plan"

    w.submit(slow, input_time_s=1.0, label="replan")
    sim_t, frames, got = 1.0, 0, []
    t0 = time.perf_counter()
    while not got and time.perf_counter() - t0 < 5.0:
        sim_t += 0.01  # the geometric loop: one frame per iteration
        frames += 1
        got = w.poll(sim_t)
        time.sleep(0.002)
    assert got and got[0].value == "plan"
    assert frames > 50, "the loop kept running while the planner worked"
    r = got[0]
    assert r.wall_s >= 0.4 and r.ready_time_s == pytest.approx(1.0 + r.wall_s)
    assert sim_t >= r.ready_time_s - 1e-9
    w.close()


def test_declared_latency_is_charged_even_when_the_job_is_fast():
    w: AsyncWorker[int] = AsyncWorker()
    w.submit(lambda: 42, input_time_s=0.5, declared_latency_s=6.376)
    time.sleep(0.05)
    assert w.poll(6.0) == []  # finished in wall time, but a GPT call takes 6.376 s of simulated time
    (r,) = w.poll(6.876)
    assert r.value == 42 and r.latency_s == pytest.approx(6.376)
    w.close()


def test_a_failing_job_reports_its_error_instead_of_disappearing():
    w: AsyncWorker[int] = AsyncWorker()

    def boom() -> int:
        raise TimeoutError("planner timed out")

    w.submit(boom, input_time_s=0.0, declared_latency_s=0.1)
    time.sleep(0.05)
    (r,) = w.poll(1.0)
    assert isinstance(r.error, TimeoutError) and r.value is None
    w.close()
