"""A real cell from its calibration file and the user's robot backend (``dualmanip live``).

The robot is the user's code: ``--robot package.module:factory`` names a callable that takes the
:class:`~dualmanip.calibration.CellCalibration` and returns a :class:`~dualmanip.robot.io.Robot`. It is
imported because the user named it on the command line; nothing a model says is ever imported or run.
The cameras are RealSense devices (:mod:`dualmanip.realsense`) named by the calibration file.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from dualmanip.calibration import CellCalibration
from dualmanip.errors import ConfigError
from dualmanip.robot.io import Robot
from dualmanip.runtime.cell import Camera

ROBOT_METHODS = ("proprio", "apply", "hold")


def load_robot(spec: str, calibration: CellCalibration) -> Robot:
    """The robot backend ``MODULE:FACTORY`` names, made by ``FACTORY(calibration)``; a one-line ConfigError
    for a malformed name, a module that does not import, or something that is not a Robot."""
    module, sep, attr = spec.partition(":")
    if not (sep and module and attr):
        raise ConfigError(f"--robot {spec!r}: give MODULE:FACTORY, e.g. my_cell.iiwa:make_robot")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(f"--robot {spec!r}: cannot import {module}: {exc}") from exc
    factory = getattr(mod, attr, None)
    if not callable(factory):
        raise ConfigError(f"--robot {spec!r}: {module} has no callable {attr}")
    robot = factory(calibration)
    missing = [m for m in ROBOT_METHODS if not callable(getattr(robot, m, None))]
    if missing:
        raise ConfigError(
            f"--robot {spec!r} made a {type(robot).__name__}, not a Robot: it has no {', '.join(missing)}()"
        )
    return robot


def realsense_cameras(
    calibration: CellCalibration, robot: Robot, *, fps: int = 30, clock: Callable[[], float] | None = None
) -> list[Camera]:
    """Every camera of the cell file as a RealSense device (by its ``serial``), the hand camera posed from
    the robot's measured TCP, frames stamped on the robot's clock (``clock``: another)."""
    from dualmanip.realsense import RealSenseCamera

    stamp = clock or (lambda: robot.proprio().time_s)

    opened: list[RealSenseCamera] = []
    try:
        for c in calibration.cameras.values():
            opened.append(
                RealSenseCamera.open(
                    c, serial=c.serial or None, fps=fps, pose_tcp=lambda: robot.proprio().T_world_tcp, clock=stamp
                )
            )
    except BaseException:
        for cam in opened:
            cam.close()
        raise
    return list(opened)
