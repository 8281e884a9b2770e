"""The geometric path at run time: per frame, segmented cloud → correspondence → transferred grasp.

:class:`GeometricPath` composes the correspondence engine (:mod:`~dualmanip.geometric.correspondence`:
network pass, warm start, heading search) with one read-out (:mod:`~dualmanip.geometric.readout`: where the
correspondence puts the grasp's contacts), chosen from the object's kind in the catalogue. It holds what
changes once per grasp (the source grasp, the read-out's anchoring) and rebuilds the grasp from the
transferred contacts (:func:`~dualmanip.geometric.transfer.reconstruct_grasp`). Every result carries a
confidence and a reason, so bad input (an empty cloud, far-away or garbage points) routes to fallback
instead of producing a confident wrong grasp.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.correspondence import (
    Correspondence,
    CorrespondenceConfig,
    CorrespondenceEngine,
    _rotation_of,
    canonical_coords,
)
from dualmanip.geometric.readout import ObjectKind, ReadOut, ReadOutConfig, read_out_for
from dualmanip.geometric.transfer import SourceGrasp, make_source_grasp, reconstruct_grasp
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class TrackerConfig:
    """The geometric path's settings (contract; the measurements behind each default: ``docs/decisions.md``)."""

    correspondence: CorrespondenceConfig = field(default_factory=CorrespondenceConfig)
    readout: ReadOutConfig = field(default_factory=ReadOutConfig)
    min_confidence: float = 0.35  # a transfer less confident than this is refused
    max_residual_m: float = 0.02  # mean distance (m) of the fitted correspondences to the cloud: above, refused
    # Contacts closer than this (m; a thin part's two faces) give no closing direction: the source's closing axis
    # is turned by the network's rigid estimate instead (see reconstruct_grasp).
    min_contact_separation_m: float = 0.02


@dataclass(frozen=True)
class TransferResult:
    ok: bool
    reason: str
    T_world_grasp: FloatArray | None
    contacts_world_m: FloatArray | None
    confidence: float
    residual_m: float
    n_visible: int
    timings_ms: dict[str, float]
    # (2,) True for a contact read from the template's estimated pose rather than an observed point
    from_template: np.ndarray | None = None


class GeometricPath:
    """``kind``: the object's kind in the catalogue (rigid, articulated, deformable), which picks the read-out
    when ``config.readout.name`` is ``auto``; ``readout``: a read-out to use instead (evaluation references)."""

    def __init__(
        self,
        checkpoint: Checkpoint,
        config: TrackerConfig = TrackerConfig(),
        *,
        kind: ObjectKind | None = None,
        seed: int = 0,
        readout: ReadOut | None = None,
    ) -> None:
        self.cfg = config
        self.readout = readout or read_out_for(checkpoint.template, config.readout, kind)
        self.transfer = self.readout.name
        self.engine = CorrespondenceEngine(
            checkpoint,
            config.correspondence,
            seed=seed,
            colour=self.transfer == "deform",
            adapted_template=getattr(self.readout, "needs_adapted_template", False),
        )
        self.template = checkpoint.template
        self.T_tmpl_norm = self.engine.T_tmpl_norm
        self.source: SourceGrasp | None = None
        self.last: Correspondence | None = None  # the latest frame's correspondence (for recordings)
        self.last_canonical: FloatArray | None = None  # the latest frame's Â_t P_ref (computed once per frame)

    def reset(self) -> None:
        """Forget the warm start and the grasp (a new object or a new episode)."""
        self.engine.reset()
        self.readout.reset()
        self.source, self.last, self.last_canonical = None, None, None

    def set_grasp(
        self,
        cloud_world_m: FloatArray,
        T_world_grasp: FloatArray,
        contacts_world_m: FloatArray,
        viewpoints_world_m: FloatArray | None = None,
        colors_rgb: np.ndarray | None = None,
    ) -> Correspondence:
        """Anchor a grasp on its source frame (once per grasp). ``viewpoints_world_m`` (the camera of each point)
        and ``colors_rgb`` (each point's colour): as the checkpoint and the read-out need them."""
        corr, _, _ = self.engine.correspond(cloud_world_m, viewpoints_world_m, colors_rgb)
        self.engine.T_world_norm = corr.T_world_norm
        self._R_world_norm_s = _rotation_of(corr.T_world_norm)
        self.readout.anchor(corr, T_world_grasp, contacts_world_m)
        self.source = make_source_grasp(T_world_grasp, contacts_world_m)
        return corr

    def update(
        self,
        cloud_world_m: FloatArray,
        viewpoints_world_m: FloatArray | None = None,
        colors_rgb: np.ndarray | None = None,
    ) -> TransferResult:
        """Transfer the anchored grasp to this frame's cloud. Never raises for bad clouds: the result's ``ok``
        is False with the reason (too few points, NaN, low confidence, large residual, missing viewpoints)."""
        if self.source is None:
            raise InvalidInputError("set_grasp() must anchor a grasp before update()")
        t0 = time.perf_counter()
        try:
            corr, timing, n_vis = self.engine.correspond(cloud_world_m, viewpoints_world_m, colors_rgb)
        except InvalidInputError as exc:
            return TransferResult(
                False, str(exc), None, None, 0.0, float("inf"), 0, {"total": 1e3 * (time.perf_counter() - t0)}
            )
        self.last = corr
        t1 = time.perf_counter()
        self.last_canonical = canonical_coords(corr, self.template.points_m)
        try:
            reading = self.readout.read(corr, fresh="reinitialised" in timing, timing=timing)
        except InvalidInputError as exc:
            return TransferResult(False, str(exc), None, None, 0.0, corr.residual_m, n_vis, timing)
        contacts = reading.contacts_m
        from_template = np.ones(len(contacts), bool) if reading.from_template is None else reading.from_template
        t2 = time.perf_counter()
        try:
            R_rel = _rotation_of(corr.T_world_norm) @ self._R_world_norm_s.T
            T = reconstruct_grasp(
                self.source,
                contacts if reading.grasp_contacts_m is None else reading.grasp_contacts_m,
                R_world_rel=R_rel,
                min_separation_m=self.cfg.min_contact_separation_m,
            )
        except InvalidInputError as exc:
            return TransferResult(False, str(exc), None, contacts, 0.0, corr.residual_m, n_vis, timing, from_template)
        timing.update(
            transfer=1e3 * (t2 - t1),
            reconstruction=1e3 * (time.perf_counter() - t2),
            total=1e3 * (time.perf_counter() - t0),
        )
        confidence = float(min(reading.confidences))
        if not (np.isfinite(corr.residual_m) and np.isfinite(confidence) and np.isfinite(T).all()):
            # Never a grasp from numbers that are not numbers (every comparison below is False for NaN).
            return TransferResult(
                False, "correspondence is not finite", None, None, 0.0, float("inf"), n_vis, timing, from_template
            )
        if corr.residual_m <= self.cfg.max_residual_m:
            self.engine.T_world_norm = corr.T_world_norm  # the pose is trusted even when a contact is not
        # The first check that fails says why the frame is not passed on; the grasp it would have given is kept.
        why = None
        if corr.residual_m > self.cfg.max_residual_m:
            why = f"correspondence residual {1e3 * corr.residual_m:.1f} mm too large"
        elif reading.refusal is not None:
            why = reading.refusal
        elif confidence < self.cfg.min_confidence:
            why = f"correspondence confidence {confidence:.2f} below {self.cfg.min_confidence}"
        return TransferResult(
            why is None, why or "ok", T, contacts, confidence, corr.residual_m, n_vis, timing, from_template
        )
