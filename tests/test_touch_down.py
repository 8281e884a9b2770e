"""The release: touch-down (lowering until the support takes the load) and the gentle opening after it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dualmanip.config import RunConfig
from dualmanip.methods.registry import get_method
from dualmanip.methods.rules import InteractionConfig
from dualmanip.robot.pick import PickPhase
from dualmanip.robot.place import GENTLE_OPEN_SPEED_M_S, PlaceConfig, PlacePhase, PlacePrimitive
from dualmanip.robot.touch_down import TouchDown, TouchDownConfig
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.sim.env import EnvConfig, TaskEnv
from dualmanip.sim.oracle import oracle_pick, oracle_release

DT_S = 0.01
LOAD_N = 14.0  # what the wrist holds up with the object hanging free (world +z)


def _lower(z_floor_m: float | None, swing_n: float = 0.0, config: TouchDownConfig = TouchDownConfig()):
    """Lower from z = 0 as the place primitive does: the TCP follows its command until the held object meets
    a stiff floor (its bottom is at the TCP's height here), which then takes the load off the wrist; the
    reading swings by ``swing_n`` (a decaying pendulum: the descent just stopped). Returns the law and the
    TCP height when it let go."""
    law = TouchDown(config, np.eye(4), 0.0)
    z_cmd, t = 0.0, 0.0
    while t < 10.0:
        z = z_cmd if z_floor_m is None else max(z_cmd, z_floor_m)
        taken = 0.0 if z_floor_m is None else 4000.0 * max(0.0, z_floor_m - z_cmd)
        swing = swing_n * np.exp(-t / 0.15) * np.sin(2 * np.pi * t / 0.22)
        T = np.eye(4)
        T[2, 3] = z
        if law.feel(np.array([0.0, 0.0, LOAD_N - taken + swing, 0, 0, 0]), T, t):
            return law, z
        if not law.taring(t):
            z_cmd = max(z_cmd - config.speed_m_s * DT_S, law.T_world_target[2, 3])
            if z_cmd <= law.T_world_target[2, 3]:
                return law, z
        t += DT_S
    raise AssertionError("the lowering neither touched nor reached its limit")


@pytest.mark.parametrize("floor_mm", [-3.0, -15.0, -30.0])
def test_lowering_stops_on_the_floor_within_a_millimetre(floor_mm):
    law, z = _lower(floor_mm / 1000, swing_n=1.0)
    assert law.touched_force_n is not None and law.touched_force_n > law.config.touch_force_n
    assert abs(z - floor_mm / 1000) < 1e-3


def test_the_swing_after_the_descent_is_not_taken_for_a_touch():
    law, z = _lower(-0.02, swing_n=2.5)  # a 2.5 N swing: over the threshold, but dying out in the tare
    assert abs(z + 0.02) < 1e-3


def test_with_nothing_below_it_goes_no_further_than_its_limit():
    law, z = _lower(None, swing_n=1.0)
    assert law.touched_force_n is None
    assert z == pytest.approx(-law.config.max_below_m)


def _sole_height_at_release(touch_down: TouchDownConfig | None, raised_m: float) -> tuple[float, PlacePrimitive]:
    """The toy picked by the oracle and placed at its release pose raised by ``raised_m``: how high its lower
    sole is (m above the table) when the gripper starts to open."""
    env = TaskEnv("toy-positioning", "static", EnvConfig(render=False))
    try:
        env.reset(0)
        sim = env.sim
        pick, kin = oracle_pick(env, lambda command, _phase: bool(env.step(command)[3]))
        assert pick.phase is PickPhase.DONE
        T_release = oracle_release(env)
        T_release[2, 3] += raised_m
        place = PlacePrimitive(kin, PlaceConfig(touch_down=touch_down))
        place.reset(T_release, env.io.proprio(), q_cmd=pick.q_cmd)
        while not place.finished and place.phase is not PlacePhase.RELEASE:
            env.step(place.step(env.io.proprio(), sim.rates.control_dt_s))
        assert place.phase is PlacePhase.RELEASE, place.failure_reason
        feet = [sim.data.xpos[sim.id("body", f"toy_foot_{s}")][2] for s in ("l", "r")]
        return min(feet) - 0.014, place  # the sole box: 8 mm below the ankle, 6 mm half-height
    finally:
        env.close()


def test_the_toy_is_lowered_onto_its_soles_instead_of_dropped():
    plain, _ = _sole_height_at_release(None, 0.02)
    lowered, place = _sole_height_at_release(TouchDownConfig(), 0.02)
    assert plain > 0.015  # let go at the plan: a fall of more than a centimetre and a half
    assert place.touch is not None and place.touch.touched_force_n is not None
    assert -0.002 < lowered < 0.004
    assert place.lowered_m == pytest.approx(plain - lowered, abs=0.004)  # what it reports it went down


def test_the_release_opens_the_fingers_at_a_bounded_speed_from_the_grip():
    env = TaskEnv("toy-positioning", "static", EnvConfig(render=False))
    try:
        env.reset(1)
        sim = env.sim
        pick, kin = oracle_pick(env, lambda command, _phase: bool(env.step(command)[3]))
        config = PlaceConfig(touch_down=TouchDownConfig(), open_speed_m_s=GENTLE_OPEN_SPEED_M_S)
        place = PlacePrimitive(kin, config)
        place.reset(oracle_release(env), env.io.proprio(), q_cmd=pick.q_cmd)
        grip, widths = None, []
        while not place.finished:
            p, releasing = env.io.proprio(), place.phase in (PlacePhase.RELEASE, PlacePhase.RETREAT)
            command = place.step(p, sim.rates.control_dt_s)
            if releasing and place.phase is not PlacePhase.DONE:  # (the squeeze, commanded 0, ends at once)
                grip = p.gripper_width_m if grip is None else grip
                widths.append(command.gripper_opening_m)
            env.step(command)
        assert place.phase is PlacePhase.DONE
        assert config.open_speed_m_s is not None and grip is not None
        assert max(widths) == pytest.approx(config.open_width_m)  # open all the way before it is done
        assert max(np.diff([grip, *widths])) <= config.open_speed_m_s * sim.rates.control_dt_s + 1e-9
        assert place.step(env.io.proprio(), sim.rates.control_dt_s).gripper_opening_m == config.open_width_m
        assert env.success().success
    finally:
        env.close()


def test_the_interaction_module_touches_down_and_opens_gently_when_asked():
    config = RunConfig(interaction=dataclasses.replace(InteractionConfig(), touch_down=True, gentle_release=True))
    env = TaskEnv("toy-positioning", "static", config.env)
    try:
        result = run_episode(env, get_method("rekep", config=config), 0, latency=LatencyPolicy(mode="modelled"))
    finally:
        env.close()
    assert result.success, result.reason
    touched = [n for n in result.notes if "touched down" in n]
    assert len(touched) == 1 and "N taken" in touched[0], result.notes
