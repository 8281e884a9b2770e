"""Write a cell's frames, joint states, transforms (and the simulator's masks) as a rosbag2 in MCAP."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from dualmanip.bag import topics
from dualmanip.calibration import CellCalibration
from dualmanip.errors import ConfigError
from dualmanip.types import CameraFrame, FloatArray, Proprioception


def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


class BagWriter:
    """``BagWriter(dir, calibration)``: a rosbag2 (MCAP) at ``dir``; ``frame``, ``joints``, ``masks``, then
    ``close`` (or use it as a context manager). Raises ConfigError if ``dir`` already exists."""

    def __init__(self, path: Path, calibration: CellCalibration, *, joint_names: tuple[str, ...]) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path, self.cal, self.joint_names = Path(path), calibration, joint_names
        if self.path.exists():
            raise ConfigError(f"{self.path} exists; a bag is written to a new folder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.ts = typestore()
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._w.open()
        self._conns: dict[str, Any] = {}
        self._T = self.ts.types
        self.messages = 0
        self._static_written = False

    def _write(self, topic: str, msgtype: str, t_s: float, msg: object) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.ts)
        self._w.write(self._conns[topic], _ns(t_s), self.ts.serialize_cdr(msg, msgtype))
        self.messages += 1

    def _header(self, t_s: float, frame_id: str) -> object:
        ns = _ns(t_s)
        stamp = self._T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return self._T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _transform(self, t_s: float, parent: str, child: str, T: FloatArray) -> object:
        g = self._T
        x, y, z, w = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
        tr = g["geometry_msgs/msg/Transform"](
            translation=g["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=g["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
        )
        return g["geometry_msgs/msg/TransformStamped"](
            header=self._header(t_s, parent), child_frame_id=child, transform=tr
        )

    def episode(self, t_s: float, info: dict[str, object]) -> None:
        """What the episode was (task, seed, instruction, catalogue): JSON on ``/dualmanip/episode``."""
        self._write(topics.EPISODE, topics.STRING, t_s, self._T[topics.STRING](data=json.dumps(info)))

    def frame(self, frame: CameraFrame) -> None:
        """One RGB-D frame: colour (``rgb8``), depth (``32FC1``, metres) and the colour camera's info."""
        g, cam = self._T, self.cal.camera(frame.camera)
        t, fid = frame.time_s, topics.optical_frame(frame.camera)
        k = cam.intrinsics
        K = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
        P = [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        roi = g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        info = g[topics.CAMERA_INFO](
            header=self._header(t, fid),
            height=k.height_px,
            width=k.width_px,
            distortion_model=cam.distortion_model,
            d=np.asarray(cam.distortion, np.float64),
            k=np.asarray(K, np.float64),
            r=np.eye(3).ravel(),
            p=np.asarray(P, np.float64),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self._write(topics.info(cam.topic), topics.CAMERA_INFO, t, info)
        if frame.rgb is not None:
            self._write(topics.color(cam.topic), topics.IMAGE, t, self._image(t, fid, frame.rgb, "rgb8"))
        depth = np.ascontiguousarray(frame.depth_m, np.float32)
        self._write(topics.depth(cam.topic), topics.IMAGE, t, self._image(t, fid, depth, "32FC1"))

    def _image(self, t_s: float, frame_id: str, data: np.ndarray, encoding: str) -> object:
        h, w = data.shape[:2]
        raw = np.ascontiguousarray(data).view(np.uint8).ravel()
        return self._T[topics.IMAGE](
            header=self._header(t_s, frame_id),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=raw.size // h,
            data=raw,
        )

    def joints(self, proprio: Proprioception, finger_positions_m: tuple[float, float]) -> None:
        """Joint states (the arm's and the two fingers') and the TCP's pose on ``/tf``; ``/tf_static`` once."""
        t = proprio.time_s
        names = list(self.joint_names)
        pos = np.concatenate([proprio.q_rad, finger_positions_m]).astype(np.float64)
        vel = np.concatenate([proprio.dq_rad_s, np.zeros(2)]).astype(np.float64)
        msg = self._T[topics.JOINT_STATE](
            header=self._header(t, ""), name=names, position=pos, velocity=vel, effort=np.zeros(0, np.float64)
        )
        self._write(topics.JOINTS, topics.JOINT_STATE, t, msg)
        tf = self._T[topics.TF_MESSAGE]
        self._write(
            topics.TF,
            topics.TF_MESSAGE,
            t,
            tf(transforms=[self._transform(t, topics.WORLD_FRAME, topics.TCP_FRAME, proprio.T_world_tcp)]),
        )
        if not self._static_written:
            fixed = [
                self._transform(t, topics.WORLD_FRAME, topics.optical_frame(c.name), c.T_world_cam(None))
                for c in self.cal.cameras.values()
                if not c.eye_in_hand
            ]
            hand = [
                self._transform(t, topics.TCP_FRAME, topics.optical_frame(c.name), c.T_tcp_cam)
                for c in self.cal.cameras.values()
                if c.T_tcp_cam is not None
            ]
            self._write(topics.TF_STATIC, topics.TF_MESSAGE, t, tf(transforms=fixed + hand))
            self._static_written = True

    def masks(self, camera: str, t_s: float, masks: dict[str, NDArray[np.bool_]]) -> None:
        """The segmenter's masks of one frame, one PNG per prompt (``header.frame_id`` = the prompt)."""
        from PIL import Image

        ns = self.cal.camera(camera).topic
        for prompt, m in masks.items():
            buf = io.BytesIO()
            Image.fromarray(np.asarray(m, np.uint8) * 255).save(buf, format="PNG", optimize=False, compress_level=1)
            msg = self._T[topics.COMPRESSED](
                header=self._header(t_s, prompt), format="png", data=np.frombuffer(buf.getvalue(), np.uint8)
            )
            self._write(topics.masks(ns), topics.COMPRESSED, t_s, msg)

    def close(self) -> None:
        self._w.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
