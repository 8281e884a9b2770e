"""Topic names and message types of a recorded cell, after the RealSense ROS 2 wrapper's.

A camera's topics live under its namespace (the calibration file's ``topic``; ``/camera`` for a RealSense
driver started with its defaults): ``<ns>/color/image_raw`` (``rgb8`` or ``bgr8``),
``<ns>/aligned_depth_to_color/image_raw`` (``32FC1`` metres or ``16UC1`` millimetres, registered to the
colour image, so the colour intrinsics are the depth's), ``<ns>/color/camera_info``. The robot:
``/joint_states`` and ``/tf`` / ``/tf_static``. What only the simulator can add, each with a standard type:
``/dualmanip/episode`` (``std_msgs/String``: JSON of the task, seed, instruction and scene catalogue) and
``<ns>/dualmanip/masks`` (``sensor_msgs/CompressedImage``, PNG; ``header.frame_id`` the prompt): the oracle
segmenter's masks, so a replay can use the same masks as the live run.
"""

from __future__ import annotations

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

JOINTS = "/joint_states"
TF = "/tf"
TF_STATIC = "/tf_static"
EPISODE = "/dualmanip/episode"
WORLD_FRAME = "world"
TCP_FRAME = "tcp"


def color(ns: str) -> str:
    return f"{ns.rstrip('/')}/color/image_raw"


def depth(ns: str) -> str:
    return f"{ns.rstrip('/')}/aligned_depth_to_color/image_raw"


def info(ns: str) -> str:
    return f"{ns.rstrip('/')}/color/camera_info"


def masks(ns: str) -> str:
    return f"{ns.rstrip('/')}/dualmanip/masks"


def optical_frame(camera: str) -> str:
    return f"{camera}_color_optical_frame"
