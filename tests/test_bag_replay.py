"""Record → replay: a simulated episode written as a rosbag2 (MCAP) and DualManip run on it offline transfer
the same grasps as the live run did, frame for frame (within 1 mm; the replay adapts on every frame, the
live run on those its tracking worker took). A bag from another writer — RealSense-style topics, 16-bit
millimetre depth, bgr8 colour, a bare .mcap — is read too; the calibration file is validated."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import TEST_PROFILE
from dualmanip.bag.reader import BagSource
from dualmanip.bag.recorded_masks import RecordedMasks
from dualmanip.calibration import load_calibration, parse_calibration
from dualmanip.commands.runtime import run_one
from dualmanip.config import RunConfig
from dualmanip.errors import ConfigError, InvalidInputError
from dualmanip.methods.adapter import Proposal
from dualmanip.methods.dualmanip import DualManipAdapter
from dualmanip.replay import replay
from dualmanip.runtime.method import LatencyPolicy
from dualmanip.scene import Catalogue

LATENCY = LatencyPolicy(vlm_call_s=0.5, local_vlm_call_s=0.5, mode="modelled", profile_path=str(TEST_PROFILE))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short single-change episode, recorded, with the live run's transferred grasps per frame time."""
    live: dict[float, np.ndarray] = {}
    adapt = DualManipAdapter.adapt

    def recording_adapt(self, obs, T_pursued):
        a = adapt(self, obs, T_pursued)
        if isinstance(a, Proposal):
            live[round(max(f.time_s for f in obs.frames.values()), 6)] = a.T_world_grasp.copy()
        return a

    DualManipAdapter.adapt = recording_adapt
    try:
        cfg = RunConfig()
        cfg = replace(cfg, env=replace(cfg.env, max_episode_s=5.0))
        bag = tmp_path_factory.mktemp("bags") / "episode"
        result, _ = run_one(
            "block-placement", "single-change", "dualmanip", 0, record=False, out=bag.parent,
            show_progress=False, latency=LATENCY, config=cfg, bag=bag,
        )  # fmt: skip
    finally:
        DualManipAdapter.adapt = adapt
    return bag, live, result


def test_replaying_the_bag_transfers_the_live_runs_grasps(recorded):
    bag, live, _ = recorded
    assert len(live) >= 3, "the live run adapted on too few frames to compare"
    cal = load_calibration(bag / "cell.yaml")
    with BagSource(bag, cal) as src:
        ep = src.episode
        catalogue = Catalogue.from_dict(ep["catalogue"])
        out = replay(
            src.observations(),
            cameras=list(cal.cameras),
            catalogue=catalogue,
            instruction=ep["instruction"],
            segmenter=RecordedMasks(src.masks(), catalogue),
            seed=ep["seed"],
        )
    replayed = {round(f.time_s, 6): np.asarray(f.T_world_grasp) for f in out.frames if f.T_world_grasp is not None}
    common = sorted(set(live) & set(replayed))
    assert len(common) >= 3, (sorted(live), sorted(replayed))
    for t in common:
        d_mm = 1000 * np.linalg.norm(live[t][:3, 3] - replayed[t][:3, 3])
        assert d_mm <= 1.0, f"frame {t:.2f} s: the replay's grasp is {d_mm:.2f} mm from the live run's"


def test_the_bag_holds_standard_topics_and_the_cell_file(recorded):
    bag, _, result = recorded
    cal = load_calibration(bag / "cell.yaml")
    assert set(cal.cameras) == {"wrist", "fixed"} and cal.cameras["wrist"].eye_in_hand
    with BagSource(bag, cal) as src:
        names = set(src.topics)
        assert {
            "/joint_states",
            "/tf",
            "/tf_static",
            "/wrist/color/image_raw",
            "/fixed/aligned_depth_to_color/image_raw",
        } <= names
        assert src.episode["task"] == "block-placement" and src.episode["seed"] == 0
        obs = list(src.observations())
    assert obs and obs[-1].time_s == pytest.approx(result["sim_time_s"], abs=0.15)
    assert all(np.isfinite(o.frames[c].depth_m).all() for o in obs for c in o.frames)


SEP = "=" * 80
HEADER = f"{SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n{SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
MSGDEFS = {  # the ROS 2 message definitions, as `ros2 bag record` embeds them
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    "uint32 step\nuint8[] data\n" + HEADER,
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort\n" + HEADER,
}


def _realsense_bag(path: Path, cal) -> None:
    """An .mcap as the RealSense ROS 2 wrapper would record it, written with the mcap library's own ROS 2
    writer (not this project's): /camera/... topics, bgr8 colour, 16UC1 depth in millimetres."""
    from mcap_ros2.writer import Writer

    k = cal.cameras["fixed"].intrinsics
    h, w = k.height_px, k.width_px
    with open(path, "wb") as fh:
        wr = Writer(fh)
        schemas = {t: wr.register_msgdef(t, text) for t, text in MSGDEFS.items()}
        for i in range(3):
            t_ns = 1_000_000_000 + i * 100_000_000
            stamp = {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}
            depth_mm = np.full((h, w), 800 + i, np.uint16)
            bgr = np.zeros((h, w, 3), np.uint8)
            bgr[..., 0] = 255  # blue, in BGR order
            for topic, enc, data, step in (
                ("/camera/color/image_raw", "bgr8", bgr, w * 3),
                ("/camera/aligned_depth_to_color/image_raw", "16UC1", depth_mm, w * 2),
            ):
                msg = {"header": {"stamp": stamp, "frame_id": "camera_color_optical_frame"}, "height": h, "width": w,
                       "encoding": enc, "is_bigendian": 0, "step": step, "data": data.tobytes()}  # fmt: skip
                wr.write_message(topic, schemas["sensor_msgs/msg/Image"], msg, log_time=t_ns, publish_time=t_ns)
            js = {"header": {"stamp": stamp, "frame_id": ""}, "name": [f"iiwa_j{j}" for j in range(1, 8)],
                  "position": [0.0, 0.3, 0.0, -1.2, 0.0, 1.2, 0.0], "velocity": [], "effort": []}  # fmt: skip
            wr.write_message(
                "/joint_states", schemas["sensor_msgs/msg/JointState"], js, log_time=t_ns, publish_time=t_ns
            )
        wr.finish()


def test_a_third_party_realsense_style_bag_is_read(recorded, tmp_path):
    bag, _, _ = recorded
    cal_file = load_calibration(bag / "cell.yaml").to_file()
    cal_file["cameras"] = {"fixed": {**cal_file["cameras"]["fixed"], "topic": "/camera"}}
    cal = parse_calibration(cal_file)
    path = tmp_path / "realsense.mcap"
    _realsense_bag(path, cal)
    with BagSource(path, cal) as src:
        assert src.episode == {} and src.masks() == {}
        obs = list(src.observations())
        with pytest.raises(InvalidInputError, match="no recorded masks"):
            RecordedMasks(src.masks(), Catalogue(()))
    assert [round(o.time_s, 3) for o in obs] == [1.0, 1.1, 1.2]
    f = obs[1].frames["fixed"]
    assert f.depth_m.dtype == np.float32 and np.allclose(f.depth_m, 0.801)  # millimetres -> metres
    assert (f.rgb[..., 2] == 255).all() and (f.rgb[..., 0] == 0).all()  # bgr8 -> RGB
    np.testing.assert_allclose(f.T_world_cam, cal.cameras["fixed"].T_world_cam(None))


def test_calibration_files_are_validated_with_one_line_reasons(recorded, tmp_path):
    bag, _, _ = recorded
    good = load_calibration(bag / "cell.yaml").to_file()
    bad_quat = {
        **good,
        "robot": {"model": "x", "T_world_base": {"position_m": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 2]}},
    }
    two_mounts = {
        **good,
        "cameras": {"fixed": {**good["cameras"]["fixed"], "T_tcp_cam": good["cameras"]["wrist"]["T_tcp_cam"]}},
    }
    bad_dist = {**good}
    bad_dist["cameras"] = {
        "fixed": {
            **good["cameras"]["fixed"],
            "intrinsics": {**good["cameras"]["fixed"]["intrinsics"], "distortion": [0.1]},
        }
    }
    cases = [
        (bad_quat, "unit quaternion"),
        (two_mounts, "exactly one of T_tcp_cam"),
        (bad_dist, "plumb_bob distortion has 5 coefficients"),
        ({**good, "schema": "other/9"}, "schema"),
        ({k: v for k, v in good.items() if k != "workspace"}, "workspace"),
    ]  # fmt: skip
    for data, reason in cases:
        with pytest.raises(ConfigError, match=reason) as e:
            parse_calibration(data)
        assert "\n" not in str(e.value)
    (tmp_path / "broken.yaml").write_text("cameras: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_calibration(tmp_path / "broken.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_calibration(tmp_path / "missing.yaml")
