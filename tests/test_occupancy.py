"""Compute occupancy: a worker works on one frame at a time in simulated time and takes the newest frame
when it frees up; in an episode, a slow adaptation gets fewer, staler frames, never parallel compute."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import TEST_PROFILE
from dualmanip.errors import InvalidInputError
from dualmanip.methods.registry import get_method
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.runtime.occupancy import OccupancyWorker
from dualmanip.sim.env import EnvConfig, TaskEnv


def _drive(latency_s: float, camera_hz: float, duration_s: float, control_dt_s: float = 0.01):
    """A control loop at 100 Hz with camera frames at ``camera_hz``: start a job whenever the worker is
    free and a newer frame exists; returns the delivered jobs."""
    worker: OccupancyWorker[int] = OccupancyWorker()
    delivered = []
    frame_dt = 1.0 / camera_hz
    for tick in range(round(duration_s / control_dt_s) + 1):
        now = round(tick * control_dt_s, 9)
        newest = round(np.floor(now / frame_dt + 1e-9) * frame_dt, 9)  # the newest frame taken by now
        for when in ("before", "after"):
            if when == "after" and worker.wants(newest):
                worker.start(tick, frame_s=newest, start_s=now, latency_s=latency_s)
            job = worker.poll(now)
            if job is not None:
                delivered.append(job)
    return delivered


def test_a_400_ms_update_at_10_hz_gives_at_most_one_result_every_400_ms_from_a_fresh_frame():
    jobs = _drive(0.4, 10.0, 10.0)
    ready = np.array([j.ready_s for j in jobs])
    assert np.all(np.diff(ready) >= 0.4 - 1e-9)  # one at a time: never two results within 400 ms
    assert 20 <= len(jobs) <= 25  # 10 s / 0.4 s, not 100 frames' worth of parallel updates
    for j in jobs:
        assert j.frame_s <= j.start_s + 1e-9  # computed from a frame that existed at its start …
        assert j.start_s - j.frame_s < 0.1 + 1e-9  # … the newest one (no queue of stale frames)
        assert j.ready_s == pytest.approx(j.start_s + 0.4)


def test_a_fast_update_takes_every_frame():
    jobs = _drive(0.02, 10.0, 2.05)
    assert len(jobs) == 21 and all(j.start_s - j.frame_s < 1e-9 for j in jobs)


@settings(max_examples=60, deadline=None)
@given(
    latency_s=st.floats(0.0, 1.0),
    camera_hz=st.sampled_from([4.0, 10.0, 15.0, 30.0]),
)
def test_property_jobs_never_overlap_and_each_takes_the_newest_frame(latency_s, camera_hz):
    jobs = _drive(latency_s, camera_hz, 3.0)
    for a, b in zip(jobs, jobs[1:], strict=False):
        assert b.start_s >= a.ready_s - 1e-9  # the next starts only once the last is delivered
        assert b.frame_s > a.frame_s  # and on a newer frame
    for j in jobs:
        assert -1e-9 <= j.start_s - j.frame_s < 1.0 / camera_hz + 1e-9


def test_the_worker_refuses_a_second_job_and_a_frame_from_the_future():
    w: OccupancyWorker[int] = OccupancyWorker()
    with pytest.raises(InvalidInputError):
        w.start(0, frame_s=1.0, start_s=0.5, latency_s=0.1)
    w.start(0, frame_s=0.5, start_s=0.5, latency_s=0.1)
    assert w.busy and not w.wants(0.6)
    with pytest.raises(InvalidInputError):
        w.start(1, frame_s=0.6, start_s=0.6, latency_s=0.1)
    assert w.poll(0.59) is None and w.poll(0.6) is not None and not w.busy


def test_in_an_episode_a_400_ms_adaptation_is_charged_and_overlaps_nothing(tmp_path):
    """OmniManip's ICP charged 400 ms (a modelled profile): its tracking jobs run one after another, each
    delivered 400 ms (plus the frame's segmentation and feasibility) after its start."""
    prof = json.loads(TEST_PROFILE.read_text())
    prof["costs_s"]["*/omnimanip.adapt"] = 0.4
    path = tmp_path / "slow.json"
    path.write_text(json.dumps(prof))
    latency = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(path))
    env = TaskEnv("block-placement", "single-change", EnvConfig(rates=Rates(camera_hz=10.0), max_episode_s=5.0))
    method = get_method("omnimanip")
    r = run_episode(env, method, 0, latency=latency, settle_s=0.1)
    jobs = [a for a in r.adaptations if not str(a["outcome"]).startswith("plan")]
    tracked = [a for a in jobs if a["latency_s"] is not None]
    assert len(tracked) >= 3, r.adaptations
    for a, b in zip(r.adaptations, r.adaptations[1:], strict=False):
        assert b["start_s"] >= a["ready_s"] - 1e-9
    for a in tracked:
        assert a["ready_s"] - a["start_s"] >= 0.4 - 1e-9
        assert a["latency_s"] >= 0.4  # frame arrival → proposed grasp, the 400 ms included
