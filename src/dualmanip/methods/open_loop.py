"""Open-loop baseline: the initial grasp, never updated (paper, "Baselines" (4)).

The semantic path plans once; the grasp it initialised is executed as planned. The only thing done per
frame is what every method must do before the robot may move: while the planned grasp has not yet been
approved on a live scene (its first check can fail on sensor noise), the *same* pose is re-checked on the
next frames. Once approved it is never changed, and no scene change is ever reacted to: no re-plan after
a failed pick either (``max_replans=0``), since that would be adaptation by another name.
"""

from __future__ import annotations

from dualmanip.methods.base import Adaptation, BaselineConfig, BaselineMethod
from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.types import Observation

OPEN_LOOP_CONFIG = BaselineConfig(max_replans=0, failures_to_replan=10)


class OpenLoop(BaselineMethod):
    name = "open-loop"
    tracks_geometry = False

    def __init__(self, config: BaselineConfig = OPEN_LOOP_CONFIG) -> None:
        super().__init__(config)

    def begin_grasp(self, result: SemanticResult, obs: Observation) -> None:
        pass  # nothing to track

    def adapt(self, obs: Observation) -> Adaptation:
        return self.planned_proposal(obs) if self.pursuing is None else None
