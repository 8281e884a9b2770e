"""Read-outs: where a frame's correspondence puts the grasp's two contacts (paper, "Grasp Transfer").

A :class:`ReadOut` is anchored once per grasp on the source frame's correspondence and contacts, then reads
each later frame's contacts with a confidence. One per kind of object, chosen from the catalogue's kind
(:func:`read_out_for`):

``rigid``       both contacts carried by the template's pose — the network's rigid estimate refined on the
                frame's cloud (trimmed point-to-plane ICP, :mod:`~dualmanip.geometric.refine`) — seen or not;
``part-rigid``  the same, the pose refined again on the part the contacts lie on (an articulated object:
                the whole-template fit compromises between parts that moved differently); a frame that
                sees too little of that part is refused;
``deform``      the template fitted frame to frame as an embedded deformation graph
                (:mod:`~dualmanip.geometric.deform`), the contacts moving with it; about a round part the
                grasp is rebuilt from the contacts turned back about the tube's axis
                (:mod:`~dualmanip.geometric.roll`).

Each confidence halves per ``confidence_halving_m`` of the fit's residual: a contact placed by a fitted
template is trusted as far as the fit is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Protocol

import numpy as np

from dualmanip.geometric.correspondence import Correspondence, _rotation_of, canonical_coords
from dualmanip.geometric.deform import Anchors, DeformationGraph, DeformConfig, Observation
from dualmanip.geometric.refine import PartRefiner, RefineConfig, TemplateRefiner
from dualmanip.geometric.roll import RoundnessConfig, fit_tube, pinch_about_axis, roll_to_source
from dualmanip.geometric.template import Template, normalizer
from dualmanip.geometry import transform_points
from dualmanip.types import FloatArray

ObjectKind = Literal["rigid", "articulated", "deformable", "fixture"]
ReadOutName = Literal["rigid", "part-rigid", "deform"]


class Reading(NamedTuple):
    """One frame's contacts (2, 3, world) and their confidences (2,); ``grasp_contacts``: the pair the grasp
    is rebuilt from when it is not the contacts themselves; ``refusal``: why the frame must not be passed
    on (None: it may)."""

    contacts_m: FloatArray
    confidences: FloatArray
    grasp_contacts_m: FloatArray | None = None
    refusal: str | None = None
    from_template: np.ndarray | None = None  # (2,) a contact placed by the fitted template (None: both are)


class ReadOut(Protocol):
    name: str

    def anchor(self, corr: Correspondence, T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> None:
        """Once per grasp: fix the contacts on the source frame's correspondence."""
        ...

    def read(self, corr: Correspondence, *, fresh: bool, timing: dict[str, float]) -> Reading:
        """A later frame's contacts. ``fresh``: the engine searched headings on this frame (its pose jumped,
        it did not follow the object). May raise :class:`InvalidInputError` (the frame cannot be read)."""
        ...

    def reset(self) -> None:
        """Forget the grasp (a new grasp, object or episode)."""
        ...


@dataclass(frozen=True)
class RigidConfig:
    """``rigid`` and ``part-rigid`` (measurements behind the defaults: ``docs/decisions.md``)."""

    refine: RefineConfig | None = field(default_factory=RefineConfig)  # None: the network's pose as it is
    # Where each frame's refinement starts: "tracked", the last refined pose carried by the network's motion
    # since; "network", the network's pose; "auto": tracked for part-rigid, network for rigid
    refine_start: Literal["auto", "tracked", "network"] = "auto"
    part_refine: RefineConfig = field(default_factory=RefineConfig)  # part-rigid: the part's own refinement
    part_margin_m: float = 0.02  # an observed point this near the part's template points (m) is the part's
    # part-rigid: the share of the part's template points with an observed point within
    # `part_coverage_radius_m` below which a frame is refused (None: no such check)
    min_part_coverage: float | None = 0.15
    part_coverage_radius_m: float = 0.005
    part_whole_iterations: int | None = 3  # part-rigid: iterations of the whole template's refinement (None: refine's)


@dataclass(frozen=True)
class ReadOutConfig:
    name: Literal["auto", "rigid", "part-rigid", "deform"] = "auto"  # auto: from the object's kind
    confidence_halving_m: float = 0.01  # the fit residual (m) at which a contact's confidence halves
    rigid: RigidConfig = field(default_factory=RigidConfig)
    deform: DeformConfig = field(default_factory=DeformConfig)
    deform_refit_residual_m: float = 0.015  # deform: a fit residual (m) above this restarts the fit from the network
    # deform: about a round tube, the grasp rebuilt from the contacts turned back about its axis (None: never)
    roll_round_parts: RoundnessConfig | None = field(default_factory=RoundnessConfig)


def resolve_read_out(name: str, kind: ObjectKind | None) -> ReadOutName:
    """``auto`` → ``rigid`` for a rigid object (or an unknown kind), ``part-rigid`` for an articulated one,
    ``deform`` for a deformable one."""
    if name != "auto":
        if name not in ("rigid", "part-rigid", "deform"):
            from dualmanip.errors import UnknownNameError

            raise UnknownNameError("read-out", name, ("auto", "rigid", "part-rigid", "deform"))
        return name  # type: ignore[return-value]
    return {"articulated": "part-rigid", "deformable": "deform"}.get(kind or "rigid", "rigid")  # type: ignore[return-value]


def read_out_for(template: Template, config: ReadOutConfig, kind: ObjectKind | None) -> ReadOut:
    name = resolve_read_out(config.name, kind)
    if name == "deform":
        return DeformReadOut(template, config)
    return RigidReadOut(template, config, part=name == "part-rigid")


def _fit_confidence(residual_m: float, halving_m: float) -> float:
    return float(0.5 ** (residual_m / halving_m))


class RigidReadOut:
    """``rigid`` / ``part-rigid`` (module docstring)."""

    def __init__(self, template: Template, config: ReadOutConfig, *, part: bool) -> None:
        self.name = "part-rigid" if part else "rigid"
        self.template, self.cfg, self.rc = template, config, config.rigid
        whole = self.rc.refine
        if part and whole is not None and self.rc.part_whole_iterations is not None:
            from dataclasses import replace

            whole = replace(whole, iterations=self.rc.part_whole_iterations)
        self.refiner = (
            TemplateRefiner(template.normalized, template.normals, template.scale_m, whole)
            if whole is not None
            else None
        )
        self._tracked = self.rc.refine_start == "tracked" or (self.rc.refine_start == "auto" and part)
        self._is_part = part
        self.part: PartRefiner | None = None  # part-rigid: the grasped part's refinement (once per grasp)
        # "tracked": the last refined pose relative to that frame's network pose, T_net⁻¹ T_fit
        self._refined_offset: FloatArray | None = None

    def reset(self) -> None:
        self.part, self._refined_offset = None, None

    def anchor(self, corr: Correspondence, T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> None:
        self.reset()
        if self._is_part and self.refiner is not None:
            self.part = self._grasped_part(self._pose(corr, fresh=True)[0], contacts_world_m)
        # The source's (refined) template pose carries the contacts in the template's frame.
        self._T_norm_world_s = np.linalg.inv(self._pose(corr, fresh=True)[0])
        self._contacts_s = np.asarray(contacts_world_m, float).copy()

    def read(self, corr: Correspondence, *, fresh: bool, timing: dict[str, float]) -> Reading:
        # After a heading search the refinement starts afresh: the search's jump corrects the network's pose, it
        # is not the object's motion.
        T_world_norm, rms_m = self._pose(corr, fresh=fresh)
        refusal = None
        if self.part is not None and self.rc.min_part_coverage is not None:
            coverage = self.part.coverage(T_world_norm, corr.points_tree, self.rc.part_coverage_radius_m)
            if coverage < self.rc.min_part_coverage:
                refusal = f"grasped part {100 * coverage:.0f} % seen (need {100 * self.rc.min_part_coverage:.0f} %)"
        contacts = transform_points(T_world_norm @ self._T_norm_world_s, self._contacts_s)
        cos = np.full(len(contacts), _fit_confidence(rms_m, self.cfg.confidence_halving_m))
        return Reading(contacts, cos, None, refusal)

    def _grasped_part(self, T_world_norm: FloatArray, contacts_world_m: FloatArray) -> PartRefiner | None:
        """The refinement of the part the contacts lie on: the template points of the geoms of the contacts'
        nearest template points under the pose ``T_world_norm``. None when that is the whole template (one
        geom) or the template has no parts (a mesh template's geoms are all -1)."""
        assert self.refiner is not None
        _, i = self.refiner.tree.query(
            transform_points(np.asarray(np.linalg.inv(T_world_norm), dtype=np.float64), contacts_world_m)
        )
        geoms = self.template.geom_ids[i]
        mask = np.isin(self.template.geom_ids, geoms)
        if (geoms < 0).any() or mask.all():
            return None
        return PartRefiner(self.refiner, mask, margin_m=self.rc.part_margin_m, cfg=self.rc.part_refine)

    def _pose(self, corr: Correspondence, *, fresh: bool) -> tuple[FloatArray, float]:
        """The template's pose — the network's, refined on the frame's cloud (then on the grasped part) — and the
        fit's RMS distance (m) of the observed points to the posed template (the network's residual without a
        refinement). It starts from the network's pose, or ("tracked", unless ``fresh``) from the last refined
        pose carried by the network's motion since: T_net,t T_net,t−1⁻¹ T_fit,t−1."""
        if self.refiner is None:
            return corr.T_world_norm, corr.residual_m
        start = corr.T_world_norm
        if self._tracked and not fresh and self._refined_offset is not None:
            start = corr.T_world_norm @ self._refined_offset
        fit = self.refiner.fit(start, corr.points_m)
        if self.part is not None:
            fit = self.part.fit(fit, corr.points_m)
        self._refined_offset = np.linalg.inv(corr.T_world_norm) @ fit.T_world_norm
        return fit.T_world_norm, fit.rms_m


class DeformReadOut:
    """``deform`` (module docstring)."""

    name = "deform"

    def __init__(self, template: Template, config: ReadOutConfig) -> None:
        self.template, self.cfg = template, config
        self.graph = DeformationGraph(template.points_m, template.normals, config.deform)  # once per object
        self._T_norm_tmpl = np.linalg.inv(normalizer(template))
        self.anchors: Anchors | None = None
        # about a round part, the source pinch about the tube's axis (`roll.pinch_about_axis`)
        self.roll_pinch: FloatArray | None = None
        self._closing_s: FloatArray | None = None

    def reset(self) -> None:
        self.anchors, self.roll_pinch, self._closing_s = None, None, None

    def anchor(self, corr: Correspondence, T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> None:
        # The grasp's fit starts from the network's rigid estimate; the contacts are fixed in the template's
        # frame under it.
        self.graph.fit_grasp(
            self._T_world_tmpl(corr), _observation(corr, canonical_coords(corr, self.template.points_m))
        )
        roll = self._roll_about_tube(contacts_world_m, T_world_grasp)
        self.roll_pinch = None if roll is None else roll[0]
        self._closing_s = np.asarray(T_world_grasp[:3, 1], float).copy()
        self.anchors = self.graph.anchor(
            contacts_world_m if roll is None else np.concatenate([contacts_world_m, roll[1]])
        )

    def read(self, corr: Correspondence, *, fresh: bool, timing: dict[str, float]) -> Reading:
        assert self.anchors is not None and self._closing_s is not None
        obs = _observation(corr, canonical_coords(corr, self.template.points_m))
        self.graph.track(obs)
        if self.graph.last_residual_m > self.cfg.deform_refit_residual_m:
            # The last fit no longer explains the cloud (a lost track): start again from the network's estimate
            # of this frame, as the warm start does for the rigid pose.
            self.graph.refit(self._T_world_tmpl(corr), obs)
            timing["deform_refit"] = 1.0
        placed = self.graph.place(self.anchors)  # the contacts, then the axis points about a round part
        contacts, ends = placed[:2], placed[2:]
        grasp_contacts = None
        if self.roll_pinch is not None:
            grasp_contacts = roll_to_source(
                contacts, ends.mean(axis=0), ends[1] - ends[0], self._closing_s, self.roll_pinch
            )
        # Trusted as far as the fit is: the median distance of the observed points to the bent template.
        cos = np.full(len(contacts), _fit_confidence(self.graph.last_residual_m, self.cfg.confidence_halving_m))
        return Reading(contacts, cos, grasp_contacts, None)

    def _roll_about_tube(
        self, contacts_world_m: FloatArray, T_world_grasp: FloatArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """About a round part: the source pinch about the tube's axis (2, 2) and two points on that axis (2, 3)
        for the graph to follow. None when the fitted template is not a round tube, or the turn is off."""
        rc = self.cfg.roll_round_parts
        tube = None if rc is None else fit_tube(self.graph.deformed()[0], contacts_world_m, T_world_grasp[:3, 0], rc)
        if rc is None or tube is None:
            return None
        pinch = pinch_about_axis(contacts_world_m, tube.centre_m, tube.axis, T_world_grasp[:3, 1])
        if pinch is None:
            return None
        step = rc.axis_anchor_m * tube.axis
        return pinch, np.stack([tube.centre_m - step, tube.centre_m + step])

    def _T_world_tmpl(self, corr: Correspondence) -> FloatArray:
        """The network's rigid estimate of the template's pose (template frame → world), scale divided out."""
        T = corr.T_world_norm @ self._T_norm_tmpl
        T[:3, :3] = _rotation_of(T)
        return T


def _observation(corr: Correspondence, canonical_m: FloatArray) -> Observation:
    """The frame as the deformation graph's fit takes it."""
    return Observation(corr.points_m, corr.normals_m, canonical_m, corr.row_mass, corr.chroma)
