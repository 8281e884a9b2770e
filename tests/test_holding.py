"""After the grasp: the monitor says when the object has left the hand, from the fingers or the cameras,
and the shared placement stops carrying an empty gripper."""

import numpy as np

from dualmanip.methods.holding import HoldConfig, HoldMonitor, ObjectLost, watched
from dualmanip.semantic.segmentation import Mask
from dualmanip.types import CameraFrame, CameraIntrinsics, Observation, Proprioception


class _Seg:
    """Masks every valid pixel: the "object" is whatever the depth image shows."""

    def segment(self, frame, prompt):
        return Mask(frame.camera, frame.depth_m > 0, 1.0, prompt)


def _frame(t: float, depth_m: float) -> CameraFrame:
    """A camera 1 m above the table looking down at a 20 x 20 px patch at ``depth_m``."""
    depth = np.zeros((40, 40))
    depth[10:30, 10:30] = depth_m
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = 1.0
    k = CameraIntrinsics(width_px=40, height_px=40, fx=200.0, fy=200.0, cx=20.0, cy=20.0)
    return CameraFrame("fixed", t, None, depth.astype(np.float32), np.full((40, 40), -1, np.int32), k, T)


def _obs(t: float, width_m: float, object_depth_m: float, tcp_z_m: float = 0.5) -> Observation:
    T = np.eye(4)
    T[2, 3] = tcp_z_m
    proprio = Proprioception(t, np.zeros(7), np.zeros(7), T, width_m)
    return Observation(t, {"fixed": _frame(np.floor(t * 10) / 10, object_depth_m)}, proprio)


def test_fingers_closed_on_nothing_for_a_tenth_of_a_second_is_a_loss():
    m = HoldMonitor(_Seg(), "object", config=HoldConfig(seen_points=10**6))  # cameras out of it
    assert all(m.check(_obs(t, 0.02, 0.5)) is None for t in np.arange(0, 0.5, 0.01))  # holding 2 cm
    said = [m.check(_obs(0.5 + k * 0.01, 0.0002, 0.5)) for k in range(15)]  # fully closed
    first = next(i for i, w in enumerate(said) if w)
    assert 9 <= first <= 11 and "closed on nothing" in said[first]


def test_the_object_seen_on_the_table_far_below_the_gripper_is_a_loss_and_held_it_is_not():
    m = HoldMonitor(_Seg(), "object")
    # held: the object's top (camera depth 0.5 m: z = 0.5 m) is at the TCP
    assert all(m.check(_obs(t, 0.02, 0.5)) is None for t in np.arange(0, 1.0, 0.01))
    # dropped: it lies on the table (z ~ 0.0), 50 cm under the TCP, while the fingers still read a width
    said = [m.check(_obs(1.0 + k * 0.01, 0.02, 1.0)) for k in range(40)]
    first = next(i for i, w in enumerate(said) if w)
    assert 19 <= first <= 31 and "cm from the gripper" in said[first]  # the third frame in a row


def test_watched_stops_a_generator_on_a_loss():
    def gen():
        for i in range(10):  # noqa: UP028 (values are sent in: a range cannot take them)
            yield i
        return "done"

    g = watched(gen(), lambda obs: "gone" if obs == 3 else None)
    out, lost = [next(g)], None
    try:
        for k in range(1, 10):
            out.append(g.send(k))
    except ObjectLost as exc:
        lost = exc
    assert lost is not None and lost.reason == "gone" and lost.obs == 3
    assert out == [0, 1, 2]  # the observation that showed the loss got no further command
