"""A cell's calibration file: its cameras (intrinsics with distortion, hand-eye extrinsics), the robot's
base pose and the workspace bounds, in one YAML file validated by a pydantic schema.

.. code-block:: yaml

    schema: dualmanip-cell/1
    robot: {model: iiwa14-2f140, T_world_base: {position_m: [0, 0, 0], quaternion_xyzw: [0, 0, 0, 1]}}
    workspace: {min_m: [0.2, -0.6, -0.05], max_m: [1.0, 0.6, 0.8]}
    cameras:
      wrist:                       # eye-in-hand: the camera's pose in the TCP frame
        topic: /wrist              # the bag / driver namespace (``/wrist/color/image_raw`` …)
        serial: "123622270882"     # optional: which device ``dualmanip live`` opens
        T_tcp_cam: {position_m: [...], quaternion_xyzw: [...]}
        intrinsics: {width_px: 320, height_px: 240, fx: 277.1, fy: 277.1, cx: 160, cy: 120,
                     distortion_model: plumb_bob, distortion: [0, 0, 0, 0, 0]}
      fixed:                       # eye-to-hand: the camera's pose in the world (robot base) frame
        topic: /camera
        T_world_cam: {...}
        intrinsics: {...}

Poses are ``position_m`` and a unit quaternion ``quaternion_xyzw`` (ROS's order), taking points in the
child frame to the parent (``T_world_cam`` maps camera points to the world). Camera frames are OpenCV's
(x right, y down, z forward), as ``sensor_msgs/CameraInfo`` has them. ``dualmanip calibration --out FILE``
writes the simulated cell's own file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy.spatial.transform import Rotation

from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.geometry import make_T
from dualmanip.types import CameraFrame, CameraIntrinsics, FloatArray

SCHEMA = "dualmanip-cell/1"
_STRICT = ConfigDict(extra="forbid", frozen=True)


class PoseSpec(BaseModel):
    model_config = _STRICT
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]

    @field_validator("position_m", "quaternion_xyzw")
    @classmethod
    def _finite(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(np.isfinite(v)):
            raise ValueError("must be finite")
        return v

    @field_validator("quaternion_xyzw")
    @classmethod
    def _unit(cls, q: tuple[float, ...]) -> tuple[float, ...]:
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-3:
            raise ValueError(f"must be a unit quaternion (its norm is {n:.4f})")
        return q

    @property
    def T(self) -> FloatArray:
        q = np.asarray(self.quaternion_xyzw, float)
        return make_T(Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(), np.asarray(self.position_m, float))

    @classmethod
    def of(cls, T: FloatArray) -> PoseSpec:
        q = Rotation.from_matrix(np.asarray(T, float)[:3, :3]).as_quat()
        return cls(position_m=tuple(float(x) for x in T[:3, 3]), quaternion_xyzw=tuple(float(x) for x in q))  # type: ignore[arg-type]


class IntrinsicsSpec(BaseModel):
    model_config = _STRICT
    width_px: int = Field(gt=0, le=8192)
    height_px: int = Field(gt=0, le=8192)
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    distortion_model: Literal["plumb_bob", "rational_polynomial", "none"] = "plumb_bob"
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _distortion_fits_its_model(self) -> IntrinsicsSpec:
        need = {"plumb_bob": 5, "rational_polynomial": 8, "none": 0}[self.distortion_model]
        if self.distortion_model != "none" and len(self.distortion) != need:
            raise ValueError(f"{self.distortion_model} distortion has {need} coefficients, got {len(self.distortion)}")
        if not all(np.isfinite(self.distortion)):
            raise ValueError("distortion coefficients must be finite")
        if not (0 <= self.cx <= self.width_px and 0 <= self.cy <= self.height_px):
            raise ValueError("the principal point (cx, cy) must lie inside the image")
        return self


class CameraSpec(BaseModel):
    model_config = _STRICT
    topic: str = ""  # the namespace of its topics in a bag or on the driver ("" : /<name>)
    serial: str = ""  # the device's serial number, for ``dualmanip live`` ("": the only one plugged in)
    intrinsics: IntrinsicsSpec
    T_tcp_cam: PoseSpec | None = None  # eye-in-hand
    T_world_cam: PoseSpec | None = None  # eye-to-hand

    @model_validator(mode="after")
    def _one_mount(self) -> CameraSpec:
        if (self.T_tcp_cam is None) == (self.T_world_cam is None):
            raise ValueError("give exactly one of T_tcp_cam (eye-in-hand) and T_world_cam (eye-to-hand)")
        return self


class RobotSpec(BaseModel):
    model_config = _STRICT
    model: str = "iiwa14-2f140"
    T_world_base: PoseSpec


class WorkspaceSpec(BaseModel):
    model_config = _STRICT
    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceSpec:
        if not all(a < b for a, b in zip(self.min_m, self.max_m, strict=True)):
            raise ValueError("every coordinate of min_m must be below max_m")
        return self


class CellFile(BaseModel):
    model_config = _STRICT
    cell_schema: Literal["dualmanip-cell/1"] = Field(alias="schema")
    robot: RobotSpec
    workspace: WorkspaceSpec
    cameras: dict[str, CameraSpec] = Field(min_length=1)


@dataclass(frozen=True)
class CameraCalibration:
    name: str
    topic: str
    intrinsics: CameraIntrinsics
    distortion_model: str
    distortion: tuple[float, ...]
    T_tcp_cam: FloatArray | None  # eye-in-hand
    T_world_cam_fixed: FloatArray | None  # eye-to-hand
    serial: str = ""

    @property
    def eye_in_hand(self) -> bool:
        return self.T_tcp_cam is not None

    def T_world_cam(self, T_world_tcp: FloatArray | None) -> FloatArray:
        """The camera's pose now: fixed, or the TCP's pose (from the measured joints) times the hand-eye."""
        if self.T_tcp_cam is None:
            assert self.T_world_cam_fixed is not None
            return self.T_world_cam_fixed
        if T_world_tcp is None:
            raise ConfigError(f"the {self.name!r} camera is on the hand: its pose needs the robot's joint states")
        return np.asarray(T_world_tcp, float) @ self.T_tcp_cam

    @property
    def distorted(self) -> bool:
        return self.distortion_model != "none" and any(abs(c) > 0 for c in self.distortion)

    def frame(
        self, t_s: float, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32], T_world_tcp: FloatArray | None
    ) -> CameraFrame:
        """A calibrated frame from one registered colour and depth pair as a driver or bag gives them: the
        sizes checked against the calibration, undistorted to its pinhole when distorted, posed."""
        k = self.intrinsics
        if depth_m.shape != (k.height_px, k.width_px) or rgb.shape[:2] != depth_m.shape:
            raise InvalidInputError(
                f"camera {self.name!r}: colour {rgb.shape[:2]} and depth {depth_m.shape} images do not match its "
                f"calibrated {k.width_px}x{k.height_px}; the depth must be registered to the colour image"
            )
        if self.distorted:
            rgb, depth_m = self.undistort(rgb, depth_m)
        return CameraFrame(self.name, t_s, rgb, depth_m, None, k, self.T_world_cam(T_world_tcp))

    def undistort(
        self, rgb: NDArray[np.uint8], depth_m: NDArray[np.float32]
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Both images remapped to the calibrated pinhole (depth by nearest neighbour: no blended edges)."""
        import cv2

        k = self.intrinsics
        K, D = k.K, np.asarray(self.distortion, float)
        m1, m2 = cv2.initUndistortRectifyMap(K, D, None, K, (k.width_px, k.height_px), cv2.CV_32FC1)
        rgb_u = np.asarray(cv2.remap(rgb, m1, m2, cv2.INTER_LINEAR), np.uint8)
        return rgb_u, np.asarray(cv2.remap(depth_m, m1, m2, cv2.INTER_NEAREST), np.float32)


@dataclass(frozen=True)
class CellCalibration:
    """A validated cell file (see the module doc)."""

    robot_model: str
    T_world_base: FloatArray
    workspace_min_m: FloatArray
    workspace_max_m: FloatArray
    cameras: dict[str, CameraCalibration]

    def camera(self, name: str) -> CameraCalibration:
        if name not in self.cameras:
            raise UnknownNameError("camera", name, self.cameras)
        return self.cameras[name]

    def require_supported_robot(self) -> None:
        """The robot this version drives: the iiwa 14 + 2F-140 model, its base at the world origin (the
        world frame is the robot's base frame: camera poses are given in it)."""
        if self.robot_model != "iiwa14-2f140":
            raise ConfigError(f"robot model {self.robot_model!r}: this version has the kinematics of iiwa14-2f140 only")
        if not np.allclose(self.T_world_base, np.eye(4), atol=1e-9):
            raise ConfigError(
                "robot.T_world_base is not the identity: give the camera poses in the robot's base frame "
                "(the world frame is the base frame in this version)"
            )

    def in_workspace(self, p_world_m: FloatArray) -> bool:
        p = np.asarray(p_world_m, float)
        return bool(np.all(p >= self.workspace_min_m) and np.all(p <= self.workspace_max_m))

    def to_file(self) -> dict[str, Any]:
        cams: dict[str, Any] = {}
        for c in self.cameras.values():
            k = c.intrinsics
            d: dict[str, Any] = {
                "topic": c.topic,
                **({"serial": c.serial} if c.serial else {}),
                "intrinsics": {
                    "width_px": k.width_px,
                    "height_px": k.height_px,
                    "fx": k.fx,
                    "fy": k.fy,
                    "cx": k.cx,
                    "cy": k.cy,
                    "distortion_model": c.distortion_model,
                    "distortion": list(c.distortion),
                },
            }
            if c.T_tcp_cam is not None:
                d["T_tcp_cam"] = PoseSpec.of(c.T_tcp_cam).model_dump()
            else:
                assert c.T_world_cam_fixed is not None
                d["T_world_cam"] = PoseSpec.of(c.T_world_cam_fixed).model_dump()
            cams[c.name] = d
        out = {
            "schema": SCHEMA,
            "robot": {"model": self.robot_model, "T_world_base": PoseSpec.of(self.T_world_base).model_dump()},
            "workspace": {
                "min_m": [float(x) for x in self.workspace_min_m],
                "max_m": [float(x) for x in self.workspace_max_m],
            },
            "cameras": cams,
        }
        return _plain(out)

    def save(self, path: Path) -> Path:
        import yaml

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(self.to_file(), sort_keys=False, default_flow_style=None))
        return path


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


def parse_calibration(data: object, *, source: str = "calibration") -> CellCalibration:
    """A cell file's contents (a mapping) as a :class:`CellCalibration`, or a one-line ConfigError."""
    try:
        f = CellFile.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        raise ConfigError(f"{source}: {where}: {e['msg']}{more}") from None
    cams = {}
    for name, c in f.cameras.items():
        k = c.intrinsics
        cams[name] = CameraCalibration(
            name=name,
            topic=c.topic or f"/{name}",
            intrinsics=CameraIntrinsics(k.width_px, k.height_px, k.fx, k.fy, k.cx, k.cy),
            distortion_model=k.distortion_model,
            distortion=tuple(k.distortion),
            T_tcp_cam=c.T_tcp_cam.T if c.T_tcp_cam else None,
            T_world_cam_fixed=c.T_world_cam.T if c.T_world_cam else None,
            serial=c.serial,
        )
    return CellCalibration(
        f.robot.model,
        f.robot.T_world_base.T,
        np.asarray(f.workspace.min_m, float),
        np.asarray(f.workspace.max_m, float),
        cams,
    )


def load_calibration(path: Path) -> CellCalibration:
    """Read and validate a cell file (YAML or JSON)."""
    import yaml

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read the calibration file {path}: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a calibration file is a mapping (schema, robot, workspace, cameras)")
    return parse_calibration(data, source=str(path))
