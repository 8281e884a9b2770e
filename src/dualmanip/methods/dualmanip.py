"""DualManip's adaptation: the fast geometric path on every frame (paper, "Geometric Path").

The semantic path, the interaction module and placement are the shared loop's
(:mod:`dualmanip.methods.interaction`); what is DualManip's own is here:

* **anchoring** (once per grasp, :meth:`DualManipAdapter.begin`): the correspondence of the plan's view
  to the pre-scanned template, the grasp's two contacts fixed in it (``A_s``, the contacts' rows), and the
  grounded region carried into template coordinates;
* **adaptation** (every frame): correspondence of the live cloud to the template (warm-started, a heading
  search when the warm start fits badly), the contacts transferred through it and the grasp rebuilt
  (rigid, part-rigid or deformation read-out, per object), small tilts levelled, the grounded region
  carried through the correspondence — no re-segmentation — and the transfer's confidence with it.

Unreliable transfers are refusals (:class:`~dualmanip.methods.adapter.Lost`); the loop never commands one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.geometric.checkpoint import default_path, load_checkpoint
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig, TransferResult, canonical_coords
from dualmanip.methods.adapter import Adaptation, Adapter, Lost, Proposal
from dualmanip.methods.interaction import InteractionMethod
from dualmanip.methods.levelling import level_small_tilt
from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.types import FloatArray, Observation


@dataclass(frozen=True)
class DualManipConfig:
    # canonical distance that keeps an observed point in the grounded region carried through the template
    region_radius_m: float = 0.015
    tracker: TrackerConfig = field(default_factory=TrackerConfig)


class DualManipAdapter(Adapter):
    name = "dualmanip"

    def __init__(self, config: DualManipConfig = DualManipConfig()) -> None:
        self.config = config
        self.last_update: TransferResult | None = None

    def attach(self, loop: InteractionMethod) -> None:
        super().attach(loop)
        entry = loop.entry
        self.path = GeometricPath(
            load_checkpoint(default_path(entry.name), expect_object=entry.name), self.config.tracker, kind=entry.kind
        )

    @property
    def reads_colour(self) -> bool:
        """The "deform" read-out fits colours; before the plan names the object, any read-out may."""
        path = getattr(self, "path", None)
        return True if path is None else bool(path.engine.colour)

    def begin(self, result: SemanticResult, obs: Observation) -> None:
        snap = result.snapshot
        self.path.reset()
        corr = self.path.set_grasp(
            snap.view.points_m,
            result.verdict.T_world_grasp,
            result.grasp.contacts_world_m,
            snap.view.viewpoints_m,
            snap.view.colors_rgb,
        )
        # The grounded region in template coordinates (once per grasp): later frames carry it through A_t.
        near = cKDTree(snap.view.points_m).query(corr.points_m)[1]
        self.region_tree = cKDTree(canonical_coords(corr, self.path.template.points_m)[snap.view.in_region[near]])

    def adapt(self, obs: Observation, T_pursued: FloatArray | None) -> Adaptation:
        loop = self.loop
        view = loop.current_view(obs)
        res = self.path.update(view.points_m, view.viewpoints_m, view.colors_rgb)
        self.last_update = res  # the transfer's result (its contacts), for recordings and replays
        loop.rename_work("dualmanip.search" if "reinitialised" in res.timings_ms else "dualmanip.warm")
        if not (
            res.ok
            and res.T_world_grasp is not None
            and self.path.last is not None
            and self.path.last_canonical is not None
        ):
            loop.last_verdict = (
                res.T_world_grasp if res.T_world_grasp is not None else np.eye(4),
                res.contacts_world_m,
                False,
                res.reason,
            )
            return Lost(res.reason)
        assert self.path.source is not None
        T_src = self.path.source.T_world_grasp
        T_rel = level_small_tilt(
            res.T_world_grasp @ np.linalg.inv(T_src), T_src[:3, 3], np.deg2rad(loop.config.min_tilt_deg)
        )
        d, _ = self.region_tree.query(self.path.last_canonical)  # computed once this frame by the transfer
        # The grounded region, carried through the template: no re-segmentation of the region.
        in_region = np.zeros(len(view.points_m), bool)
        src_idx = cKDTree(view.points_m).query(self.path.last.points_m)[1]
        in_region[src_idx[d < self.config.region_radius_m]] = True
        return Proposal(T_rel @ T_src, view.points_m, in_region, res.confidence)
