"""What the tracking worker does with a frame: the plan's check when a plan arrives, then, on each frame it
takes, the shared rules, the adapter's adaptation, feasibility and the gate (see
:mod:`dualmanip.methods.interaction`). Each job's work is metered and charged; the verdict is delivered at
``start + latency``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.interaction.gate import ApprovedGrasp
from dualmanip.methods.adapter import Adaptation, Lost, Proposal
from dualmanip.methods.perception import object_view
from dualmanip.methods.rules import unchanged_since, within_deadband
from dualmanip.methods.semantic_job import SemanticResult
from dualmanip.runtime.latency import WorkMeter
from dualmanip.runtime.occupancy import AdaptationRecord, OccupancyWorker
from dualmanip.semantic.segmentation import prompt_for
from dualmanip.types import FloatArray, Observation

if TYPE_CHECKING:
    from dualmanip.methods.interaction import InteractionMethod

FAILED = "failed"  # payload of a delivered update that was lost or refused
BLIND = "blind"  # payload of an update on a frame that hardly shows the object
Worker = OccupancyWorker[ApprovedGrasp | str | None]


def frame_time(obs: Observation) -> float:
    """Time (s) of the newest camera frame in ``obs`` (-1 without frames)."""
    return max((f.time_s for f in obs.frames.values()), default=-1.0)


class TrackingJobs:
    """The tracking worker's jobs for one loop; ``_ref_tree``: the object cloud of the last fresh approval
    (the unchanged-scene rule compares frames with it)."""

    def __init__(self, loop: InteractionMethod) -> None:
        self.loop = loop
        self._ref_tree: cKDTree | None = None

    def _check_plan(self, result: SemanticResult, obs: Observation) -> tuple[ApprovedGrasp | None, str]:
        """The plan's grasp on the latest frame (the plan is a model call old), see ``plan_region``."""
        if self.loop.config.plan_region == "carry":
            return self.loop.approve(self.loop.planned_proposal(obs), obs)
        with self.loop.meter.work(self.loop.ctx.segmentation_kind):
            latest = object_view(
                obs.frames,
                self.loop.ctx.segmenter,
                self.loop.object_prompt,
                prompt_for(self.loop.grasp_stage.active),
                colour=False,
            )
        if len(latest.points_m) < 32:
            latest = result.snapshot.view
        approved, why = self.loop.approve(
            Proposal(result.verdict.T_world_grasp, latest.points_m, latest.in_region, 1.0), obs
        )
        self._ref_tree = cKDTree(latest.points_m) if approved is not None else None
        return approved, why

    def _update(
        self, obs: Observation, meter: WorkMeter, T_pursued: FloatArray | None
    ) -> tuple[ApprovedGrasp | str | None, bool, str]:
        """One frame of the shared rules, the adaptation, feasibility and the gate (see the module
        docstring), its work recorded in ``meter``. Returns the payload to deliver (an approval,
        ``FAILED``, ``BLIND`` or None: nothing new), whether the adapter judged the frame (its time to
        that verdict is an adaptation latency) and the outcome for the log."""
        cfg, tracks = self.loop.config, self.loop.adapter.tracks_geometry
        self.loop.meter = meter
        try:
            if tracks and T_pursued is not None and (cfg.blind_points or cfg.unchanged):
                view = self.loop.current_view(obs)
                if len(view.points_m) < cfg.blind_points:
                    self.loop._stats.geometric_updates += tracks
                    self.loop.last_verdict = (
                        np.eye(4),
                        None,
                        False,
                        f"object hardly visible ({len(view.points_m)} points)",
                    )
                    return BLIND, False, "blind"
                if cfg.unchanged:
                    with meter.work("recheck.unchanged"):
                        same = unchanged_since(
                            self._ref_tree, view.points_m, cfg.unchanged_tol_m, cfg.unchanged_fraction
                        )
                    if same:
                        self.loop._stats.geometric_updates += tracks
                        recheck = Proposal(np.array(T_pursued, float), view.points_m, np.ones(len(view.points_m), bool))
                        return self._verdict(recheck, obs, fresh=False, judged=False, prefix="unchanged, ")
            with meter.work(f"{self.loop.adapter.work_prefix}.adapt") as w:
                self.loop._adapt_work = w
                a = self.loop.adapter.adapt(obs, T_pursued)
                self.loop._adapt_work = None
            self.last_adaptation: Adaptation = a
            if a is None:
                return None, False, "nothing to update"
            self.loop._stats.geometric_updates += tracks
            if isinstance(a, Lost):
                self.loop._stats.rejected_grasps += 1
                return FAILED, tracks, f"lost: {a.reason}"
            if tracks and a.T_world_grasp[2, 3] < cfg.min_tcp_z_m:
                T = a.T_world_grasp.copy()
                T[2, 3] = cfg.min_tcp_z_m
                a = a._replace(T_world_grasp=T)
            fresh = True
            deadband = np.deg2rad(cfg.deadband_deg)
            if (
                tracks
                and cfg.deadband_m > 0
                and T_pursued is not None
                and within_deadband(a.T_world_grasp, T_pursued, cfg.deadband_m, deadband)
            ):
                # The scene has not changed beyond the adaptation's noise: re-check the pursued grasp itself
                # on this frame (collision, reachability, object between the pads). Its region verdict and
                # confidence are those it was approved with.
                n = len(a.object_points_m)
                a, fresh = Proposal(np.array(T_pursued, float), a.object_points_m, np.ones(n, bool)), False
            return self._verdict(a, obs, fresh=fresh, judged=tracks, prefix="")
        finally:
            self.loop.meter = WorkMeter(self.loop.entry.name)

    def _verdict(
        self, p: Proposal, obs: Observation, *, fresh: bool, judged: bool, prefix: str
    ) -> tuple[ApprovedGrasp | str | None, bool, str]:
        approved, why = self.loop.approve(p, obs)
        if approved is None:
            self.loop._stats.rejected_grasps += 1
            return FAILED, judged, f"{prefix}refused: {why}"
        if fresh and self.loop.config.unchanged:
            self._ref_tree = cKDTree(p.object_points_m)  # a fresh adaptation was approved on this frame
        return approved, judged, f"{prefix}approved"

    def judge(
        self, obs: Observation, T_pursued: FloatArray | None
    ) -> tuple[ApprovedGrasp | str | None, str, Adaptation]:
        """One frame through the shared rules at once, off the clock (a replay): what would be delivered,
        the outcome, and the adapter's own proposal (None when a rule decided without adapting)."""
        self.last_adaptation = None
        payload, _, outcome = self._update(obs, WorkMeter(self.loop.entry.name), T_pursued)
        return payload, outcome, self.last_adaptation

    def check_plan(self, result: SemanticResult, obs: Observation) -> tuple[ApprovedGrasp | None, str]:
        """The adapter anchors on the plan and its grasp is re-checked on ``obs``, off the clock (a replay)."""
        self.loop.adapter.begin(result, obs)
        return self._check_plan(result, obs)

    def plan_check(self, worker: Worker, result: SemanticResult, obs: Observation) -> None:
        """The tracking worker's first job on a plan: the adapter anchors on it (once per grasp) and the
        plan's grasp is re-checked on the latest frame; its approval reaches the robot at start + charge."""
        frame_t = frame_time(obs)
        meter = WorkMeter(self.loop.entry.name)
        self.loop.meter = meter
        try:
            with meter.work(f"{self.loop.adapter.work_prefix}.anchor"):
                self.loop.adapter.begin(result, obs)
            approved, why = self._check_plan(result, obs)
        finally:
            self.loop.meter = WorkMeter(self.loop.entry.name)
        if approved is None:
            self.loop.event(obs.time_s, f"initial grasp rejected on the latest scene: {why}")
        job = worker.start(approved, frame_s=frame_t, start_s=obs.time_s, latency_s=self.loop.model.charge_s(meter))
        outcome = "plan: approved" if approved is not None else f"plan: refused: {why}"
        self.loop.adaptations.append(AdaptationRecord(job.frame_s, job.start_s, job.ready_s, None, outcome))

    def start(
        self,
        worker: Worker,
        obs: Observation,
        frame_t: float,
        T: FloatArray | None,
    ) -> None:
        """The tracking worker takes this frame: run the update now, deliver it at start + its charge."""
        meter = WorkMeter(self.loop.entry.name)
        payload, judged, outcome = self._update(obs, meter, T)
        job = worker.start(payload, frame_s=frame_t, start_s=obs.time_s, latency_s=self.loop.model.charge_s(meter))
        lat = (job.start_s - frame_t + self.loop.model.charge_s(meter.until_proposal())) if judged else None
        self.loop.adaptations.append(AdaptationRecord(job.frame_s, job.start_s, job.ready_s, lat, outcome))
        if lat is not None:
            self.loop._stats.adaptation_latency_s.append(lat)
