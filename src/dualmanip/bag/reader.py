"""Read a recorded cell as the observations a method sees: frames with their poses, and proprioception.

:class:`BagSource` reads a rosbag2 (a folder with ``metadata.yaml``) or a bare ``.mcap`` file, from
this project's writer or another (the RealSense ROS 2 wrapper's topic names; ``16UC1`` millimetre or
``32FC1`` metre depth; ``rgb8`` or ``bgr8`` colour), through the cell's calibration file: each camera's
topics are found under its ``topic`` namespace, a distorted image is undistorted to the calibrated
pinhole, the wrist camera's pose is the TCP's (forward kinematics of the recorded joint states, from the
robot's base pose) times its hand-eye transform, the fixed camera's is its extrinsics. Anything missing
or malformed is a one-line :class:`~dualmanip.errors.InvalidInputError` naming the topic.
"""

from __future__ import annotations

import bisect
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dualmanip.bag import topics
from dualmanip.bag.writer import typestore
from dualmanip.calibration import CameraCalibration, CellCalibration
from dualmanip.errors import InvalidInputError
from dualmanip.robot.kinematics import ArmKinematics
from dualmanip.robot.mjcf import ARM_JOINTS, FINGER_JOINTS
from dualmanip.types import CameraFrame, Observation, Proprioception

PAIR_TOL_S = 0.02  # a depth image belongs to the colour image this close to it (aligned streams share stamps)


def _stamp_s(msg: Any) -> float:
    return float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9


def decode_image(msg: Any, topic: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` as an array: (H, W, 3) uint8 RGB, or (H, W) float32 metres for depth."""
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding)
    data = np.asarray(msg.data, np.uint8)
    kinds = {
        "rgb8": (np.uint8, 3),
        "bgr8": (np.uint8, 3),
        "32FC1": (np.float32, 1),
        "16UC1": (np.uint16, 1),
        "mono16": (np.uint16, 1),
    }
    if enc not in kinds:
        raise InvalidInputError(f"{topic}: image encoding {enc!r} is not one of {', '.join(kinds)}")
    dtype, ch = kinds[enc]
    row = w * ch * np.dtype(dtype).itemsize
    step = int(msg.step) or row
    if h <= 0 or w <= 0 or step < row or data.size < step * h:
        raise InvalidInputError(
            f"{topic}: a {w}x{h} {enc} image with step {step} needs {step * h} bytes, got {data.size}"
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    arr = arr.reshape(h, w, ch) if ch > 1 else arr.reshape(h, w)
    if enc == "bgr8":
        return np.ascontiguousarray(arr[..., ::-1])
    if enc in ("16UC1", "mono16"):
        return arr.astype(np.float32) * 1e-3  # millimetres (REP 118), 0 = no return
    if enc == "32FC1":
        out = arr.astype(np.float32)
        out[~np.isfinite(out)] = 0.0
        return out
    return np.asarray(arr, np.uint8)


@dataclass
class _Pending:
    rgb: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)  # stamp ns -> (t, image)
    depth: dict[int, tuple[float, np.ndarray]] = field(default_factory=dict)


class BagSource:
    """``BagSource(path, calibration)``: iterate :meth:`observations`; :attr:`episode` is the recorded
    episode's description (``{}`` for another writer's bag); :meth:`masks` the recorded masks, if any."""

    def __init__(self, path: Path, calibration: CellCalibration) -> None:
        from rosbags.rosbag2 import Reader

        self.path, self.cal = Path(path), calibration
        if not self.path.exists():
            raise InvalidInputError(f"no bag at {self.path}")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # rosbags' own errors (a corrupt or foreign file): one line, the path named
            raise InvalidInputError(
                f"{self.path} is not a readable rosbag2 / MCAP file ({exc})".splitlines()[0]
            ) from None
        self.ts = typestore()
        self.topics = {c.topic: c for c in self._reader.connections}
        for cam in self.cal.cameras.values():
            for t in (topics.color(cam.topic), topics.depth(cam.topic)):
                if t not in self.topics:
                    raise InvalidInputError(
                        f"{self.path} has no {t} (camera {cam.name!r}); its topics: {', '.join(sorted(self.topics)) or 'none'}"
                    )
        if topics.JOINTS not in self.topics:
            raise InvalidInputError(f"{self.path} has no {topics.JOINTS}: the robot's joints locate the wrist camera")
        self.kin = ArmKinematics.for_robot()
        self.episode: dict[str, Any] = self._episode()
        self._joints = self._read_joints()

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _messages(self, names: list[str]) -> Iterator[tuple[str, Any]]:
        conns = [self.topics[n] for n in names if n in self.topics]
        if not conns:  # (rosbags reads every topic when given none)
            return
        for conn, _, raw in self._reader.messages(connections=conns):
            try:
                yield conn.topic, self.ts.deserialize_cdr(raw, conn.msgtype)
            except Exception as exc:
                raise InvalidInputError(
                    f"{self.path}: a {conn.msgtype} on {conn.topic} does not decode ({exc})"
                ) from None

    def _episode(self) -> dict[str, Any]:
        for _, msg in self._messages([topics.EPISODE]):
            try:
                return dict(json.loads(msg.data))
            except (ValueError, TypeError) as exc:
                raise InvalidInputError(f"{self.path}: {topics.EPISODE} is not JSON ({exc})") from None
        return {}

    def _read_joints(self) -> tuple[list[float], list[Proprioception]]:
        times: list[float] = []
        states: list[Proprioception] = []
        T_base = self.cal.T_world_base
        for _, msg in self._messages([topics.JOINTS]):
            names = list(msg.name)
            missing = [j for j in ARM_JOINTS if j not in names]
            if missing:
                raise InvalidInputError(f"{topics.JOINTS} has no {', '.join(missing)} (it names {', '.join(names)})")
            pos = np.asarray(msg.position, float)
            vel = np.asarray(msg.velocity, float) if len(msg.velocity) == len(names) else np.zeros(len(names))
            idx = [names.index(j) for j in ARM_JOINTS]
            q = pos[idx]
            if not np.all(np.isfinite(q)):
                raise InvalidInputError(f"{topics.JOINTS} at {_stamp_s(msg):.3f} s has non-finite joint positions")
            width = float(sum(pos[names.index(j)] for j in FINGER_JOINTS if j in names))
            t = _stamp_s(msg)
            times.append(t)
            states.append(Proprioception(t, q, vel[idx], T_base @ self.kin.fk(q), width))
        if not states:
            raise InvalidInputError(f"{self.path}: {topics.JOINTS} holds no messages")
        return times, states

    def proprio_at(self, t_s: float) -> Proprioception:
        """The last joint state at or before ``t_s`` (the first one before it begins)."""
        times, states = self._joints
        i = bisect.bisect_right(times, t_s + 1e-9) - 1
        return states[max(i, 0)]

    def masks(self) -> dict[tuple[str, int], dict[str, NDArray[np.bool_]]]:
        """Recorded masks per (camera, stamp ns): prompt -> (H, W) bool. Empty for a bag without them."""
        from PIL import Image

        by_ns = {topics.masks(c.topic): c.name for c in self.cal.cameras.values()}
        out: dict[tuple[str, int], dict[str, NDArray[np.bool_]]] = {}
        for topic, msg in self._messages(list(by_ns)):
            ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            img = np.asarray(Image.open(io.BytesIO(bytes(np.asarray(msg.data, np.uint8)))))
            out.setdefault((by_ns[topic], ns), {})[str(msg.header.frame_id)] = img > 127
        return out

    def observations(self) -> Iterator[Observation]:
        """One observation per new set of RGB-D frames, in time order: the frames that arrived together
        (within :data:`PAIR_TOL_S`; synchronised cameras), every other camera's latest, and the joint state
        at the newest frame's time."""
        cams = {topics.color(c.topic): c for c in self.cal.cameras.values()}
        cams |= {topics.depth(c.topic): c for c in self.cal.cameras.values()}
        pending = {c.name: _Pending() for c in self.cal.cameras.values()}
        latest: dict[str, CameraFrame] = {}
        staged: dict[str, CameraFrame] = {}
        for topic, msg in self._messages(list(cams)):
            cam = cams[topic]
            t = _stamp_s(msg)
            if staged and t > max(f.time_s for f in staged.values()) + PAIR_TOL_S:
                yield self._observe(latest, staged)
            img = decode_image(msg, topic)
            p = pending[cam.name]
            is_depth = topic == topics.depth(cam.topic)
            (p.depth if is_depth else p.rgb)[int(round(t * 1e9))] = (t, img)
            frame = self._pair(cam, p)
            if frame is not None:
                if cam.name in staged:
                    yield self._observe(latest, staged)
                staged[cam.name] = frame
        if staged:
            yield self._observe(latest, staged)

    def _observe(self, latest: dict[str, CameraFrame], staged: dict[str, CameraFrame]) -> Observation:
        latest.update(staged)
        t = max(f.time_s for f in staged.values())
        staged.clear()
        return Observation(time_s=t, frames=dict(latest), proprio=self.proprio_at(t))

    def _pair(self, cam: CameraCalibration, p: _Pending) -> CameraFrame | None:
        for kd, (td, depth) in sorted(p.depth.items()):
            match = min(p.rgb.items(), key=lambda kv: abs(kv[1][0] - td), default=None)
            if match is None or abs(match[1][0] - td) > PAIR_TOL_S:
                continue
            kr, (_, rgb) = match
            for k in [k for k in p.depth if k <= kd]:
                del p.depth[k]
            for k in [k for k in p.rgb if k <= kr]:
                del p.rgb[k]
            return self._frame(cam, td, rgb, depth)
        return None

    def _frame(self, cam: CameraCalibration, t_s: float, rgb: np.ndarray, depth: np.ndarray) -> CameraFrame:
        return cam.frame(t_s, rgb, depth, self.proprio_at(t_s).T_world_tcp if cam.eye_in_hand else None)
