"""duck-in-bucket — a task of your own, found through the ``dualmanip.tasks`` entry point.

Task description
    The duck you added with ``dualmanip object add --mesh duck.obj --name duck --scale 0.05 --up y`` lies
    on the table; the robot drops it into a tall bucket (radius 9 cm, 14 cm tall).
Randomisations
    Duck position and heading; bucket position. The single and continuous changes are the default ones:
    the shared perturber drags and turns the duck.
Success conditions
    The duck's centre of mass is inside the bucket, below its rim, at rest and released.

Declare it in your package's ``pyproject.toml``::

    [project.entry-points."dualmanip.tasks"]
    duck_in_bucket = "my_tasks.duck_in_bucket"

then ``pip install -e .`` your package: ``dualmanip tasks`` lists ``duck-in-bucket`` and ``run``,
``bench --task``, ``corr-eval`` and ``train`` take it like a built-in task.
"""

from __future__ import annotations

import numpy as np

from dualmanip.objects.mjcf import body_name, object_xml
from dualmanip.objects.store import load_object
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.sim.perturbation import perturber_xml
from dualmanip.sim.tasks.base import Layout, SuccessResult, Task, TaskState
from dualmanip.sim.tasks.common import container_xml, drop_above, pose_xyz_yaw, sample_separated
from dualmanip.sim.tasks.registry import register_task
from dualmanip.sim.tasks.user_objects import FINGERS, top_down_grasp
from dualmanip.sim.world import SceneExtras

RADIUS_M, HEIGHT_M = 0.09, 0.14


@register_task
class DuckInBucket(Task):
    name = "duck-in-bucket"
    instruction = "drop the duck into the bucket"
    category = "general"
    active_object = "duck"

    @property
    def body(self) -> str:
        return body_name(load_object("duck"))

    def catalogue(self) -> Catalogue:
        duck = ObjectEntry(
            name="duck",
            aliases=("rubber duck",),
            bodies=(self.body,),
            root_body=self.body,
            kind="rigid",
            manipulable=True,
            regions=(Region("body", "the duck's body", (self.body,)),),
            description="a yellow rubber duck",
        )
        bucket = ObjectEntry(
            name="bucket",
            aliases=("pail", "container"),
            bodies=("bucket",),
            root_body="bucket",
            kind="fixture",
            manipulable=False,
            regions=(Region("opening", "the open top of the bucket", ("bucket",)),),
            description="a tall red bucket",
        )
        return Catalogue((duck, bucket))

    def sample_layout(self, rng: np.random.Generator, seed: int) -> Layout:
        duck_xy, bucket_xy = sample_separated(rng, 2, 0.27, margin_m=0.05)
        return Layout(
            seed,
            {
                self.body: pose_xyz_yaw(duck_xy[0], duck_xy[1], 0.001, rng.uniform(-np.pi, np.pi)),
                "bucket": pose_xyz_yaw(bucket_xy[0], bucket_xy[1], 0.0, 0.0),
            },
        )

    def scene(self, layout: Layout) -> SceneExtras:
        duck = object_xml(load_object("duck"), layout.poses[self.body])
        bucket = container_xml(
            "bucket", layout.poses["bucket"], radius_m=RADIUS_M, height_m=HEIGHT_M, rgba="0.8 0.2 0.2 1"
        )
        pw, pe = perturber_xml(self.body)
        return SceneExtras(assets=duck.assets, worldbody=duck.body + bucket + pw, equality=pe, files=duck.files)

    def check_success(self, state: TaskState) -> SuccessResult:
        p = state.data.xipos[state.body_id(self.body)]  # the duck's centre of mass
        c = state.pos("bucket")
        if np.linalg.norm(p[:2] - c[:2]) > RADIUS_M - 0.005:
            return SuccessResult(False, "the duck is outside the bucket", "placement off")
        if p[2] > HEIGHT_M:
            return SuccessResult(False, "the duck rests above the bucket's rim", "on the rim")
        if state.in_contact((self.body,), FINGERS):
            return SuccessResult(False, "the duck is still in the gripper", "not released")
        if state.speed(self.body) > 0.05:
            return SuccessResult(False, "the duck is still moving", "still moving")
        return SuccessResult(True, "the duck is in the bucket")

    def oracle_grasp(self, state: TaskState) -> np.ndarray:
        return top_down_grasp(state, load_object("duck"))

    def oracle_place(self, state: TaskState, T_world_tcp: np.ndarray, T_tcp_object: np.ndarray) -> np.ndarray:
        return drop_above(state.pos("bucket") + np.array([0.0, 0.0, HEIGHT_M + 0.04]), T_world_tcp, T_tcp_object)
