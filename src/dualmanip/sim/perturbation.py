"""Seeded, physical scene changes: a hidden mocap body welded to the object drags, turns and (for
articulated objects) re-poses it, as a person nudging the object would.

* ``static`` — nothing happens.
* ``single-change`` — *during execution*: armed when the method's first approved grasp is pursued (the
  episode's timeline says so, :meth:`Perturber.on_milestone`; never before a plan exists), it starts
  once the arm has covered ``trigger_fraction`` of its way from where it stood then to that grasp, or
  its TCP comes within ``trigger_distance_m`` of the active object's root body, whichever is first. The
  object is then displaced by ``displacement_m`` and turned by ``yaw_rad`` over ``duration_s``
  (min-jerk), optional joint targets are ramped, then it is let go.
* ``continuous`` — also *during execution*: from the method's first approved grasp (when the arm sets
  off towards it) the object follows a smooth seeded path (sum of sinusoids around its start, plus a
  yaw oscillation and oscillating joint targets) until it is grasped.

Harnesses that keep the robot at home (``corr-eval``'s sequences, the change-size report) start the
change on the clock instead (:meth:`Perturber.start_at`).

The plan is drawn from the episode seed only, so every method meets the same perturbation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from dualmanip.geometry import make_T, yaw_matrix
from dualmanip.sim.tasks.base import Setting, TaskState
from dualmanip.types import FloatArray

PERTURBER_BODY = "perturber"
PERTURBER_WELD = "perturber_weld"
SECOND_BODY = "perturber2"  # a second hand, for a change that bends the object between the two
SECOND_WELD = "perturber2_weld"


def perturber_xml(body: str, second: str | None = None) -> tuple[str, str]:
    """(worldbody, equality) MJCF fragments: an invisible mocap body and an inactive weld to ``body`` (and
    a second pair welded to ``second``)."""
    world, eq = "", ""
    for hand, weld, target in ((PERTURBER_BODY, PERTURBER_WELD, body), (SECOND_BODY, SECOND_WELD, second)):
        if target is None:
            continue
        world += f'<body name="{hand}" mocap="true" pos="0 0 -0.5"/>'
        # A soft weld: it drags the object through contacts and friction rather than teleporting it.
        eq += (
            f'<weld name="{weld}" body1="{hand}" body2="{target}" active="false" '
            f'relpose="0 0 0 1 0 0 0" solref="0.03 1" solimp="0.9 0.95 0.001"/>'
        )
    return world, eq


@dataclass(frozen=True)
class PerturbationPlan:
    setting: Setting
    body: str
    # single-change
    trigger_distance_m: float = 0.25
    trigger_fraction: float = 0.7  # of the arm's way to the first approved grasp
    displacement_m: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0
    duration_s: float = 1.0
    joint_targets: dict[str, float] = field(default_factory=dict)  # actuator name → target (rad)
    # continuous
    start_s: float = 0.3  # harnesses with the robot at home start the path here (Perturber.start_at)
    amplitudes_m: tuple[float, float] = (0.0, 0.0)
    periods_s: tuple[float, float] = (8.0, 10.0)
    phases_rad: tuple[float, float] = (0.0, 0.0)
    yaw_amplitude_rad: float = 0.0
    yaw_period_s: float = 9.0
    joint_amplitudes: dict[str, float] = field(default_factory=dict)
    joint_period_s: float = 5.0
    # Two hands (a second one on ``second_body``, its weld from perturber_xml(body, second)): both move with
    # the displacement and turn about the trigger body (the grasped part's centre) by the yaw, and each turns
    # about it by ``bend_rad`` more, the two in opposite senses: the object bends there, by 2·bend_rad.
    # Single-change: the final bend; continuous: its amplitude, oscillating with ``bend_period_s``.
    second_body: str | None = None
    bend_rad: float = 0.0
    bend_period_s: float = 5.0

    def path_offsets(self, times_s: FloatArray) -> FloatArray:
        """(T, 2) a continuous plan's planar offsets at ``times_s`` (before the first second's ease-in)."""
        a, ph = np.array(self.amplitudes_m)[:, None], np.array(self.phases_rad)[:, None]
        p = np.array(self.periods_s)[:, None]
        return (a * (np.sin(2 * np.pi * np.asarray(times_s)[None] / p + ph) - np.sin(ph))).T

    @classmethod
    def sample(
        cls,
        setting: Setting,
        body: str,
        rng: np.random.Generator,
        *,
        max_displacement_m: float = 0.2,
        min_displacement_m: float = 0.05,
        max_yaw_rad: float = np.pi / 2,
        continuous_amplitude_m: tuple[float, float] = (0.04, 0.08),
        joints: tuple[str, ...] = (),
        joint_range_rad: float = 0.8,
    ) -> PerturbationPlan:
        """Draw a plan sized like a person nudging the object (5-20 cm, up to 90 degrees)."""
        if setting == "static":
            return cls(setting, body)
        if setting == "single-change":
            d = rng.uniform(min_displacement_m, max_displacement_m)
            ang = rng.uniform(-np.pi, np.pi)
            return cls(
                setting,
                body,
                displacement_m=(d * np.cos(ang), d * np.sin(ang)),
                yaw_rad=float(rng.uniform(-max_yaw_rad, max_yaw_rad)),
                duration_s=float(rng.uniform(0.8, 1.4)),
                # Close enough that the robot is committed to its approach (the pre-grasp stands 12 cm off).
                trigger_distance_m=float(rng.uniform(0.08, 0.16)),
                joint_targets={j: float(rng.uniform(-joint_range_rad, joint_range_rad)) for j in joints},
                trigger_fraction=float(rng.uniform(0.5, 0.9)),  # drawn last: the other draws keep their values
            )
        return cls(
            setting,
            body,
            amplitudes_m=tuple(rng.uniform(*continuous_amplitude_m, size=2)),
            periods_s=tuple(rng.uniform(7.0, 11.0, size=2)),
            phases_rad=tuple(rng.uniform(0, 2 * np.pi, size=2)),
            yaw_amplitude_rad=float(rng.uniform(0.3, 0.7)),
            yaw_period_s=float(rng.uniform(8.0, 12.0)),
            joint_amplitudes={j: float(rng.uniform(0.3, joint_range_rad)) for j in joints},
            joint_period_s=float(rng.uniform(4.0, 7.0)),
        )


class Perturber:
    """Runs a :class:`PerturbationPlan` inside an episode; call :meth:`update` every control tick."""

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, plan: PerturbationPlan, *, trigger_body: str | None = None
    ) -> None:
        """``trigger_body``: the body whose distance to the TCP triggers a single change (default: the
        perturbed body; the env passes the active object's root, which is where grasps go)."""
        self.model, self.data, self.plan = model, data, plan
        self.trigger_body = trigger_body or plan.body
        self.state = TaskState(model, data)
        self.active = False
        self.finished = plan.setting == "static"
        self.started_at_s: float | None = None
        self.ended_at_s: float | None = None
        self.events: list[tuple[float, str]] = []
        # single-change: armed at the first approved grasp, with where the TCP stood then and the grasp's target
        self._armed: tuple[FloatArray, FloatArray] | None = None
        self._start_at_s: float | None = None  # start_at(): a scheduled single change
        self._T0: FloatArray | None = None
        self._q0: dict[str, float] = {}
        self._T0_second: FloatArray | None = None
        self._centre0: FloatArray | None = None
        if plan.setting != "static":
            self._eq, self._mocap = self._hand(PERTURBER_WELD, PERTURBER_BODY)
            self._eq2, self._mocap2 = self._hand(SECOND_WELD, SECOND_BODY) if plan.second_body else (-1, -1)
            names = list(plan.joint_targets) + list(plan.joint_amplitudes)
            self._act = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names}

    def _hand(self, weld: str, body: str) -> tuple[int, int]:
        eq = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_EQUALITY, weld)
        b = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        if eq < 0 or b < 0 or self.model.body_mocapid[b] < 0:
            raise ValueError(f"scene lacks the perturber's {body!r}: add perturber_xml(...) to the task's scene")
        return eq, int(self.model.body_mocapid[b])

    @property
    def happened(self) -> bool:
        return self.started_at_s is not None

    def start_at(self, time_s: float) -> None:
        """Start the change at ``time_s`` whatever the arm does (harnesses that keep the robot at home:
        ``corr-eval``'s sequences, the change-size report)."""
        self._start_at_s = float(time_s)

    def on_milestone(self, name: str, time_s: float, T_world_grasp: FloatArray | None, tcp_world_m: FloatArray) -> None:
        """The episode's timeline: the first approved grasp arms the change (see the module docstring)."""
        if name == "first_grasp_approved" and T_world_grasp is not None and self._armed is None:
            self._armed = (np.array(tcp_world_m, float), np.array(T_world_grasp[:3, 3], float))
            self.events.append((time_s, "change armed (first approved grasp)"))

    def _grab(self, t: float) -> None:
        T = self.state.T_world(self.plan.body)
        self._T0 = T
        self._set_mocap(T)
        self.data.eq_active[self._eq] = 1
        if self.plan.second_body:
            self._T0_second = self.state.T_world(self.plan.second_body)
            self._centre0 = self.state.pos(self.trigger_body).copy()
            self._set_mocap(self._T0_second, self._mocap2)
            self.data.eq_active[self._eq2] = 1
        self._q0 = {n: float(self.data.ctrl[i]) for n, i in self._act.items()}
        self.active, self.started_at_s = True, t
        self.events.append((t, "perturbation started"))

    def _release(self, t: float, why: str) -> None:
        if self.active:
            self.data.eq_active[self._eq] = 0
            if self.plan.second_body:
                self.data.eq_active[self._eq2] = 0
        self.active, self.finished = False, True
        self.ended_at_s = t
        self.events.append((t, f"perturbation ended ({why})"))

    def _set_mocap(self, T: FloatArray, mocap: int | None = None) -> None:
        m = self._mocap if mocap is None else mocap
        self.data.mocap_pos[m] = T[:3, 3]
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, T[:3, :3].reshape(-1))
        self.data.mocap_quat[m] = q

    def update(self, t: float, tcp_world_m: FloatArray, object_grasped: bool) -> None:
        p = self.plan
        if self.finished:
            return
        if object_grasped:
            if self.active:
                self._release(t, "object grasped")
            elif p.setting == "continuous":
                self.finished = True
            return
        if not self.active:
            if self._start_at_s is not None and t >= self._start_at_s:
                self._grab(t)
                return
            if self._armed is None:
                return  # no approved grasp yet: the arm is not executing anything
            if p.setting == "continuous":
                self._grab(t)  # the arm sets off: the object moves from now until it is grasped
                return
            tcp0, goal = self._armed
            covered = 1.0 - np.linalg.norm(goal - tcp_world_m) / max(float(np.linalg.norm(goal - tcp0)), 1e-6)
            near = np.linalg.norm(self.state.pos(self.trigger_body) - tcp_world_m) < p.trigger_distance_m
            if near or covered >= p.trigger_fraction:
                self._grab(t)
            return
        assert self._T0 is not None and self.started_at_s is not None
        tau = t - self.started_at_s
        if p.setting == "single-change":
            s = float(np.clip(tau / p.duration_s, 0.0, 1.0))
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5
            offset = np.array([*p.displacement_m, 0.0]) * blend
            yaw = p.yaw_rad * blend
            bend = p.bend_rad * blend
            joint = {n: self._q0[n] + (p.joint_targets[n] - self._q0[n]) * blend for n in p.joint_targets}
        else:
            ramp = min(1.0, tau / 1.0)  # ease in so the first tug is gentle
            offset = ramp * np.array([*p.path_offsets(np.array([tau]))[0], 0.0])
            bend = ramp * p.bend_rad * np.sin(2 * np.pi * tau / p.bend_period_s)
            yaw = ramp * p.yaw_amplitude_rad * np.sin(2 * np.pi * tau / p.yaw_period_s)
            joint = {
                n: self._q0[n] + ramp * a * np.sin(2 * np.pi * tau / p.joint_period_s)
                for n, a in p.joint_amplitudes.items()
            }
        if self._T0_second is None or self._centre0 is None:
            R = yaw_matrix(yaw) @ self._T0[:3, :3]
            self._set_mocap(make_T(R, self._T0[:3, 3] + offset))
        else:  # two hands: turned about the centre by the yaw, and by the bend in opposite senses
            c = self._centre0
            for T0, sense, mocap in ((self._T0, 1.0, self._mocap), (self._T0_second, -1.0, self._mocap2)):
                R = yaw_matrix(yaw + sense * bend)
                self._set_mocap(make_T(R @ T0[:3, :3], c + R @ (T0[:3, 3] - c) + offset), mocap)
        for n, v in joint.items():
            self.data.ctrl[self._act[n]] = v
        if p.setting == "single-change" and tau > p.duration_s + 0.2:
            self._release(t, "change complete")
