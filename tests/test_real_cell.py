"""The real cell's code path (``RealCell``, ``dualmanip live``) against stand-in hardware: a user's Robot and
Cameras written against the interfaces alone, here driven by the simulator behind them. The dry run
commands nothing; execution commands only what the gate approved; bad set-up gives one-line errors."""

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.calibration import parse_calibration
from dualmanip.errors import ConfigError, WorkspaceError
from dualmanip.live import load_robot
from dualmanip.methods.registry import get_method
from dualmanip.replay import replay
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.runtime.cell import RealCell
from dualmanip.runtime.clock import Rates
from dualmanip.runtime.episode import run_episode
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.sim.cell import SimCell
from dualmanip.sim.env import EnvConfig, TaskEnv

FAST_ENV = EnvConfig(rates=Rates(camera_hz=4.0), max_episode_s=30.0)
LATENCY = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(TEST_PROFILE))


class StandInHardware:
    """A Robot (``proprio``, ``apply``, ``hold``) and its cameras, as a user's driver would expose them.
    ``free_running``: the world runs on by itself between reads (a dry run, where nothing is applied)."""

    def __init__(self, free_running: bool) -> None:
        self.sim = SimCell(TaskEnv("block-placement", "single-change", FAST_ENV))
        self.obs = self.sim.reset(0)
        self.free_running, self.applied = free_running, []

    def proprio(self):
        if self.free_running:
            self.obs, _ = self.sim.step(None)
        return self.obs.proprio

    def apply(self, command):
        assert np.all(np.isfinite(command.q_target_rad))
        self.applied.append((self.obs.time_s, command))
        self.obs, _ = self.sim.step(command)

    def hold(self):
        return self.sim.hold()

    def cameras(self):
        hw = self

        class Cam:
            def __init__(self, name):
                self.name = name

            def frame(self):
                return hw.obs.frames.get(self.name)

        return [Cam(n) for n in sorted(self.obs.frames)]


def _cell(hw: StandInHardware, max_episode_s: float = 30.0, workspace_m=None) -> RealCell:
    return RealCell(
        hw,
        hw.cameras(),
        name="stand-in",
        instruction=hw.sim.instruction,
        catalogue=hw.sim.catalogue,
        segmenter=hw.sim.segmenter,
        rates=FAST_ENV.rates,
        max_episode_s=max_episode_s,
        sleep=False,
        workspace_m=workspace_m,
    )


def test_a_dry_run_judges_live_frames_and_commands_nothing():
    hw = StandInHardware(free_running=True)
    try:
        result = replay(
            _cell(hw).watch(3.0),
            cameras=[c.name for c in hw.cameras()],
            catalogue=hw.sim.catalogue,
            instruction=hw.sim.instruction,
            segmenter=hw.sim.segmenter,
        )
    finally:
        hw.sim.close()
    assert result.plan and result.frames
    assert result.frames[-1].time_s - result.planned_at_s < 3.0 + 1e-6
    assert sum(f.approved for f in result.frames) > 0  # the approved grasps are shown ...
    assert hw.applied == []  # ... and nothing reaches the robot


def test_execution_on_a_real_cell_commands_only_what_the_gate_approved():
    hw = StandInHardware(free_running=False)
    method = get_method("dualmanip")
    try:
        workspace = (np.array([0.15, -0.75, -0.02]), np.array([1.05, 0.75, 0.9]))  # the simulated cell's
        r = run_episode(_cell(hw, 4.0, workspace), method, 0, latency=LATENCY, settle_s=0.0)
    finally:
        hw.sim.close()
    assert "not judged" in r.reason  # a real cell has no referee
    assert 3.9 <= r.sim_time_s <= 4.2  # the robot's clock ends the episode
    approved_s = [rec.time_s for rec in method.gate.log if rec.approved]
    assert hw.applied and approved_s, "the arm was never commanded to a grasp"
    q0 = hw.applied[0][1].q_target_rad
    moving = [t for t, c in hw.applied if np.linalg.norm(c.q_target_rad - q0) > 1e-6]
    assert moving, "the arm never moved"
    assert min(moving) >= min(approved_s)  # it held still until the gate approved a grasp


def test_a_command_that_leaves_the_calibrated_workspace_is_not_sent():
    hw = StandInHardware(free_running=False)
    kin = ArmKinematics.for_robot()
    nowhere = (np.array([5.0, 5.0, 5.0]), np.array([6.0, 6.0, 6.0]))
    try:
        with pytest.raises(WorkspaceError, match="outside the calibrated workspace.*the arm holds"):
            run_episode(_cell(hw, 4.0, nowhere), get_method("dualmanip"), 0, latency=LATENCY, settle_s=0.0)
    finally:
        hw.sim.close()
    assert hw.applied  # the holds it was told
    tcp = [kin.fk(c.q_target_rad)[:3, 3] for _, c in hw.applied]
    assert not any(np.all(p >= nowhere[0]) and np.all(p <= nowhere[1]) for p in tcp)
    assert np.allclose(hw.applied[-1][1].q_target_rad, hw.applied[-2][1].q_target_rad)  # it held


_CELL = {
    "schema": "dualmanip-cell/1",
    "robot": {"T_world_base": {"position_m": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}},
    "workspace": {"min_m": [0, -1, 0], "max_m": [1, 1, 1]},
    "cameras": {
        "fixed": {
            "serial": "123",
            "T_world_cam": {"position_m": [1, 0, 1], "quaternion_xyzw": [0, 0, 0, 1]},
            "intrinsics": {"width_px": 64, "height_px": 48, "fx": 50, "fy": 50, "cx": 32, "cy": 24},
        }
    },
}


def make_robot(calibration):  # a factory as a user's module has one: FACTORY(calibration) -> Robot
    return StandInHardware(free_running=True)


def not_a_robot(calibration):
    return object()


@pytest.mark.parametrize(
    "spec, message",
    [
        ("no_colon", "give MODULE:FACTORY"),
        ("no_such_module_xyz:make", "cannot import no_such_module_xyz"),
        ("test_real_cell:missing", "has no callable missing"),
        ("test_real_cell:not_a_robot", "not a Robot: it has no proprio, apply, hold()"),
    ],
)
def test_a_robot_backend_that_cannot_be_loaded_says_why(spec, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_robot(spec, parse_calibration(_CELL))


def test_a_users_robot_factory_is_called_with_the_calibration():
    cal = parse_calibration(_CELL)
    assert cal.camera("fixed").serial == "123" and parse_calibration(cal.to_file()).camera("fixed").serial == "123"
    robot = load_robot("test_real_cell:make_robot", cal)
    try:
        assert robot.proprio().q_rad.shape == (7,)
    finally:
        robot.sim.close()


def test_a_cell_this_version_cannot_drive_is_refused_in_one_line():
    other_arm = _CELL | {"robot": {"model": "ur5e", "T_world_base": _CELL["robot"]["T_world_base"]}}
    with pytest.raises(ConfigError, match="kinematics of iiwa14-2f140 only"):
        parse_calibration(other_arm).require_supported_robot()
    moved = _CELL | {"robot": {"T_world_base": {"position_m": [0.1, 0, 0], "quaternion_xyzw": [0, 0, 0, 1]}}}
    with pytest.raises(ConfigError, match="give the camera poses in the robot's base frame"):
        parse_calibration(moved).require_supported_robot()
    parse_calibration(_CELL).require_supported_robot()
