"""`dualmanip corr-eval`: contact-transfer error against exact ground truth, for the network and — on the
same frames — rigid ICP (trimesh) and non-rigid CPD (pycpd).

Sequences come from the task world: a source frame at the start of an episode (where the oracle's grasp
gives the two contacts, on the object's whole surface: :func:`surface_contacts`), then target
frames after the setting's perturbation has moved/deformed the object. Ground truth: the contacts'
material coordinates at the source, mapped to where that material is at the target. A predicted contact
that *is* an observed point (a read-out that picked one) is scored at that pixel's *noise-free* position, so
the error measures correspondence, not the depth sensor's noise; every other prediction (a template or model
placed on the frame: ICP, CPD, the network's rigid and deformation read-outs) is scored where it was predicted
(:func:`_scored`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.checkpoint import Checkpoint
from dualmanip.geometric.evaluation.sequences import Frame, Sequence, make_sequences
from dualmanip.geometric.tracker import GeometricPath, TrackerConfig, TransferResult
from dualmanip.geometry import transform_points

# A prediction this near an observed point is that point (float rounding only): see `_scored`.
OBSERVED_TOL_M = 1e-6


def _snap(frame: Frame, pts: np.ndarray, radius_m: float = np.inf) -> np.ndarray:
    """Noise-free position of the observed point nearest to each of ``pts`` (K, 3) that has one within
    ``radius_m``; the others stay where they are (see :func:`_scored`)."""
    d, i = cKDTree(frame.noisy_m).query(pts)
    return np.where((d <= radius_m)[:, None], frame.clean_m[i], pts)


def _scored(frame: Frame, pts: np.ndarray) -> np.ndarray:
    """Where a prediction (K, 3) is scored, the same rule for every method: a prediction that is one of the
    frame's observed points at that pixel's noise-free position (the score then measures the choice of point,
    not the depth sensor's noise); any other where it was predicted.

    Until 2026-12-17 every prediction within 15 mm of the cloud was moved onto its nearest observed point.
    That scored a correct prediction of a contact the cameras do not see, but which lies within 15 mm of a
    seen one (the far edge of the toy's torso), at the seen point: on the toy's dev episodes a contact
    predicted 0.6 mm from the truth, 12.5 mm from the nearest observed point, was scored 15.4 mm off."""
    return _snap(frame, pts, OBSERVED_TOL_M)


def _icp_step(prev: np.ndarray, cur: np.ndarray, T_acc: np.ndarray) -> np.ndarray:
    """Accumulated rigid motion source → ``cur``: ICP of the previous frame onto this one (trimesh),
    initialised by the centroid shift, composed onto ``T_acc``."""
    import trimesh

    T0 = np.eye(4)
    T0[:3, 3] = cur.mean(0) - prev.mean(0)
    sub = np.random.default_rng(0).choice(len(prev), min(len(prev), 1024), replace=False)
    T, _, _ = trimesh.registration.icp(prev[sub], cur, initial=T0, max_iterations=50, threshold=1e-6)
    return T @ T_acc


def _cpd(src: np.ndarray, dst: np.ndarray, contacts: np.ndarray, n: int = 400) -> np.ndarray:
    from pycpd import DeformableRegistration

    rng = np.random.default_rng(0)
    Y = src[rng.choice(len(src), min(n, len(src)), replace=False)]
    Xt = dst[rng.choice(len(dst), min(n, len(dst)), replace=False)]
    # The contacts ride along as two extra source points, so their registered positions come out directly.
    reg = DeformableRegistration(
        X=Xt, Y=np.vstack([Y, contacts]), alpha=2.0, beta=0.05, max_iterations=60, tolerance=1e-5
    )
    TY, _ = reg.register()
    return TY[-len(contacts) :]


def track(path: GeometricPath, seq: Sequence, *, colour: bool = True) -> Iterator[tuple[TransferResult, float]]:
    """The tracker over one sequence as at run time: reset, the grasp anchored on the source frame, then every
    frame in order (only the target frames are scored). Yields each target frame's result and its update's wall
    time (s). ``colour``: give the tracker the frames' colours."""

    def rgb(f: Frame) -> np.ndarray | None:
        return f.rgb if colour else None

    path.reset()
    path.set_grasp(seq.source.noisy_m, seq.T_world_grasp, seq.contacts_m, seq.source.viewpoints_m, rgb(seq.source))
    for frame, between in zip(seq.targets, seq.between, strict=True):
        for mid in between:
            path.update(mid.noisy_m, mid.viewpoints_m, rgb(mid))
        t0 = time.perf_counter()
        res = path.update(frame.noisy_m, frame.viewpoints_m, rgb(frame))
        yield res, time.perf_counter() - t0


def evaluate(
    ck: Checkpoint,
    task: str,
    setting: str,
    seeds: range,
    *,
    baselines: bool = True,
    sinkhorn: str = "dustbin",
    transfers: tuple[str, ...] = (),
    tracker: TrackerConfig | None = None,
    cache: Path | None = None,
) -> dict[str, object]:
    """Errors of the network with the tracker's default read-out ("network") and, on the same frames, with
    each read-out in ``transfers`` ("network[NAME]"), rigid ICP ("icp") and non-rigid CPD ("cpd")."""
    from dataclasses import replace

    from dualmanip.geometric.evaluation import object_kind
    from dualmanip.geometric.evaluation.references import REFERENCES, CanonicalReadOut, reference_read_out
    from dualmanip.geometric.readout import ReadOutConfig

    seqs = make_sequences(task, setting, seeds, cache=cache)
    if not seqs:
        raise InvalidInputError(
            f"no {task} {setting} seed in {seeds.start}..{seeds.stop - 1} gives ground-truth contacts: the oracle "
            "grasp's pads close on no part of the object's surface in the first frame of each"
        )
    kind = object_kind(ck)
    base = tracker or TrackerConfig()
    cfg = replace(base, correspondence=replace(base.correspondence, sinkhorn=sinkhorn))  # type: ignore[arg-type]

    def make(readout: str = "auto", *, reference: str | None = None) -> GeometricPath:
        if reference is not None:
            return GeometricPath(ck, cfg, kind=kind, readout=reference_read_out(reference, ck.template))
        return GeometricPath(ck, replace(cfg, readout=ReadOutConfig(name=readout)), kind=kind)  # type: ignore[arg-type]

    paths = {"network": make()}
    # The canonical reference read-out with every contact on its nearest observed point: what reading contacts
    # from observed points alone gives (see the visibility floor).
    paths["network[observed-only]"] = GeometricPath(
        ck, cfg, kind=kind, readout=CanonicalReadOut(ck.template, hidden_contact_m=None)
    )
    for mode in transfers:
        paths[f"network[{mode}]"] = make(reference=mode) if mode in REFERENCES else make(mode)
    # The "deform" read-out uses colour when it has it: the same read-out without colour, to show what it adds.
    depth_only = [f"{n}[depth-only]" for n, p in paths.items() if p.transfer == "deform"]
    paths.update({n: make("deform") for n in depth_only})
    colour = {n: n not in depth_only for n in paths}
    errors: dict[str, list[float]] = {**{k: [] for k in paths}, "icp": [], "cpd": []}
    untwisted: dict[str, list[float]] = {k: [] for k in errors}  # the same predictions against `untwisted_m`
    floor: list[float] = []  # the truth's distance to the nearest observed point (see the report's key)
    floor_untwisted: list[float] = []
    times: dict[str, list[float]] = {k: [] for k in errors}
    # The tracker's own routing: which target frames it passed on (``TransferResult.ok``: confident, residual small)
    # and the errors of those frames' contacts — a wrong contact passed on is one a robot would act on.
    passed: dict[str, list[bool]] = {k: [] for k in paths}
    passed_errors: dict[str, list[float]] = {k: [] for k in paths}
    worst: dict[str, list[float]] = {k: [] for k in paths}  # each frame's worse contact error

    def score(name: str, pred: np.ndarray, frame: Frame, truth: np.ndarray, truth_u: np.ndarray) -> None:
        """``pred`` (2, 3) against the strict truth and the twist-free one (one scoring rule, `_scored`)."""
        if not np.all(np.isfinite(pred)):
            errors[name] += [np.inf, np.inf]
            untwisted[name] += [np.inf, np.inf]
            return
        at = _scored(frame, pred)
        errors[name] += list(np.linalg.norm(at - truth, axis=1))
        untwisted[name] += list(np.linalg.norm(at - truth_u, axis=1))

    for seq in seqs:
        for frame, truth, truth_u in zip(seq.targets, seq.truth_m, seq.untwisted_m, strict=True):
            floor += list(np.linalg.norm(_snap(frame, truth) - truth, axis=1))
            floor_untwisted += list(np.linalg.norm(_snap(frame, truth_u) - truth_u, axis=1))
        for name, path in paths.items():
            scored = zip(track(path, seq, colour=colour[name]), seq.targets, seq.truth_m, seq.untwisted_m, strict=True)
            for (res, dt), frame, truth, truth_u in scored:
                times[name].append(dt)
                pred = res.contacts_world_m if res.contacts_world_m is not None else np.full((2, 3), np.inf)
                score(name, pred, frame, truth, truth_u)
                passed[name].append(res.ok)
                worst[name].append(max(errors[name][-2:]))
                if res.ok:
                    passed_errors[name] += errors[name][-2:]
        if not baselines:
            continue
        # ICP tracks frame to frame (warm-started, as a rigid tracker would run); CPD registers the source
        # directly onto the target (seconds per pair: it could not run every frame).
        icp_T = np.eye(4)
        icp_prev = seq.source.noisy_m
        for frame, truth, truth_u, between in zip(seq.targets, seq.truth_m, seq.untwisted_m, seq.between, strict=True):
            for mid in between:  # ICP, like the tracker, sees every frame
                icp_T = _icp_step(icp_prev, mid.noisy_m, icp_T)
                icp_prev = mid.noisy_m
            t0 = time.perf_counter()
            icp_T = _icp_step(icp_prev, frame.noisy_m, icp_T)
            icp_prev = frame.noisy_m
            times["icp"].append(time.perf_counter() - t0)
            score("icp", transform_points(icp_T, seq.contacts_m), frame, truth, truth_u)
            t0 = time.perf_counter()
            moved = _cpd(seq.source.noisy_m, frame.noisy_m, seq.contacts_m)
            times["cpd"].append(time.perf_counter() - t0)
            score("cpd", moved, frame, truth, truth_u)

    return {
        "task": task,
        "object": ck.object,
        "setting": setting,
        "seeds": list(seeds),
        "sequences": len(seqs),
        "sinkhorn": sinkhorn,
        # The truth's distance to the nearest *observed* point: a read-out limited to observed points (the
        # network's observed-only read-out) has at least this much error.
        "visibility_floor": _stats(floor),
        "methods": {k: _stats(errors[k], times[k]) for k in errors if errors[k]},
        "routed": {k: _routed(passed[k], passed_errors[k], worst[k]) for k in paths if passed[k]},
        **({"twist_free": _twist_free(floor_untwisted, untwisted)} if _has_axisymmetric_parts(task) else {}),
    }


def _stats(errors_m: list[float], times_s: list[float] | None = None) -> dict[str, float]:
    """Median, p90 and share under 1 cm of contact errors, and (with ``times_s``) the median time per frame."""
    a = np.asarray(errors_m)
    if not len(a):
        return {}
    out = {
        "median_mm": round(1e3 * float(np.median(a)), 2),
        "p90_mm": round(1e3 * float(np.percentile(a, 90)), 2),
        "under_1cm_pct": round(100 * float(np.mean(a < 0.01)), 1),
        "n_contacts": len(a),
    }
    if times_s is not None:
        out["ms_per_frame"] = round(1e3 * float(np.median(times_s)), 1) if times_s else float("nan")
    return out


def _routed(passed: list[bool], errors_m: list[float], worst_m: list[float]) -> dict[str, object]:
    """The share of target frames the tracker passed on, and the errors of their contacts: all of them, and the
    share over 2 cm (a confident wrong grasp); and of the frames with a contact over 2 cm off, the share the
    check refused (``wrong_refused_pct``, with how many such frames there were)."""
    a = np.asarray(errors_m)
    wrong = np.asarray(worst_m) > 0.02
    ok = np.asarray(passed, bool)
    return {
        "passed_pct": round(100 * float(np.mean(passed)), 1),
        "passed": _stats(errors_m),
        "passed_over_2cm_pct": round(100 * float(np.mean(a > 0.02)), 1) if len(a) else 0.0,
        "wrong_frames": int(wrong.sum()),
        "wrong_refused_pct": round(100 * float(np.mean(~ok[wrong])), 1) if wrong.any() else None,
    }


def _has_axisymmetric_parts(task: str) -> bool:
    from dualmanip.sim.tasks.registry import get_task

    t = get_task(task)
    return bool(t.catalogue().get(t.active_object).axisymmetric_bodies)


def _twist_free(floor: list[float], errors: dict[str, list[float]]) -> dict[str, object]:
    """The same predictions scored against where the contacts' material would be had no axisymmetric part
    (``ObjectEntry.axisymmetric_bodies``) spun about its own axis: the error a depth-only method could avoid.
    Reported beside the strict figures, never instead of them."""
    return {"visibility_floor": _stats(floor), "methods": {k: _stats(e) for k, e in errors.items() if e}}
