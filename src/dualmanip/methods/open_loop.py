"""Open-loop baseline: the initial grasp, never updated (paper, "Baselines" (4)).

The semantic path plans once; the grasp it initialised is executed as planned. The only thing done per
frame is what every method must do before the robot may move: while the planned grasp has not yet been
approved on a live scene (its first check can fail on sensor noise), the *same* pose is re-checked on the
next frames. Once approved it is never changed, and no scene change is ever reacted to: no re-plan after
a failed pick either (``max_replans=0``), since that would be adaptation by another name.
"""

from __future__ import annotations

from dualmanip.methods.adapter import Adaptation, Adapter
from dualmanip.types import FloatArray, Observation


class OpenLoop(Adapter):
    name = "open-loop"
    tracks_geometry = False

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        return self.loop.planned_proposal(obs) if self.loop.pursuing is None else None
