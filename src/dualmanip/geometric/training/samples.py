"""Turning rendered observations into normalised training views and pairs (numpy → torch).

A view is one observation (the fused cloud of both cameras, or one camera alone — partial views are part
of the job) cleaned and sampled to ``n_points`` exactly as at run time, then expressed in the normalised
template frame after undoing a *warm-start* pose: the true rigid fit of its labels, perturbed the way the
tracker's previous-frame estimate would be wrong (a few degrees of yaw, a few centimetres).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dualmanip.geometric.normals import estimate_normals
from dualmanip.geometric.preprocess import PreprocessConfig, prepare_cloud
from dualmanip.geometric.template import normalizer
from dualmanip.geometric.training.losses import View
from dualmanip.geometry import invert_T, make_T, weighted_rigid_fit


@dataclass(frozen=True)
class SampleConfig:
    # Training sees 512-point observations against a fixed 512-point farthest-point subset of the
    # template: 4x cheaper Sinkhorn and pairwise terms on this CPU; the encoder's neighbourhood scales
    # with density, and inference runs at the paper's 1024 / 1024.
    n_points: int = 512
    n_template: int = 512
    warm_yaw_rad: float = np.deg2rad(25.0)
    warm_tilt_rad: float = np.deg2rad(4.0)
    warm_shift_m: float = 0.02
    fused_prob: float = 0.6  # else a single camera's view
    pair_radius_m: float = 0.004  # material-coordinate distance that makes two points a pair
    fill_samples: int = 256


class ViewSampler:
    def __init__(
        self, arrays: dict[str, np.ndarray], cfg: SampleConfig = SampleConfig(), *, normals: bool = False
    ) -> None:
        """``normals``: give each view its points' normals (for a network that takes them; else ``None``)."""
        from dualmanip.geometric.training.dataset import template_of

        self.a, self.cfg, self.normals = arrays, cfg, normals
        self.template = template_of(arrays)
        self.T_tmpl_norm = normalizer(self.template)
        self.h, self.w = (int(x) for x in arrays["image_hw"])
        self.n_frames = int(arrays["frame"].max()) + 1
        order = np.argsort(arrays["frame"], kind="stable")
        bounds = np.searchsorted(arrays["frame"][order], np.arange(self.n_frames + 1))
        self._frame_idx = [order[bounds[i] : bounds[i + 1]] for i in range(self.n_frames)]
        # Frames where the object is (nearly) hidden teach nothing and cannot be matched at run time either.
        self.usable = np.array([i for i in range(self.n_frames) if len(self._frame_idx[i]) >= 128])
        if len(self.usable) < 2:
            from dualmanip.errors import InvalidInputError

            raise InvalidInputError(
                f"{self.template.name}: only {len(self.usable)} of {self.n_frames} rendered frames see the object "
                "with 128 points or more; render more frames (--frames), or is the object too small to see?"
            )
        self._mask_cache: dict[int, np.ndarray] = {}
        from dualmanip.geometric.template import farthest_point_indices

        sub = np.union1d(farthest_point_indices(self.template.points_m, cfg.n_template), arrays["kp_idx"])
        self.template_subset = sub
        # Keypoint indices re-expressed in the subset.
        self.kp_idx = torch.as_tensor(np.searchsorted(sub, arrays["kp_idx"]), dtype=torch.long)
        self.P_ref = torch.as_tensor(self.template.normalized[sub], dtype=torch.float32)
        self.N_ref = torch.as_tensor(self.template.normals[sub], dtype=torch.float32)  # the normalised frame's too

    def _mask_dist(self, obs: int) -> np.ndarray:
        if obs not in self._mask_cache:
            mask = np.unpackbits(self.a["mask"][obs])[: self.h * self.w].reshape(self.h, self.w).astype(bool)
            self._mask_cache[obs] = distance_transform_edt(~mask).astype(np.float32)
        return self._mask_cache[obs]

    def view(self, frame: int, rng: np.random.Generator) -> tuple[View, np.ndarray]:
        """One normalised view of ``frame``; also returns its material coordinates in metres (for pairs)."""
        c = self.cfg
        idx = self._frame_idx[frame]
        cams = self.a["cam"][idx]
        main = int(rng.integers(2))
        if rng.random() > c.fused_prob and (cams == main).sum() >= 128:
            idx = idx[cams == main]
        elif (cams == main).sum() < 16:
            main = 1 - main
        cfg = PreprocessConfig(n_points=c.n_points, fill_with_repeats=True)  # a batch's views have one size
        prep = prepare_cloud(self.a["pts"][idx].astype(np.float64), rng, cfg)
        sel = idx[prep.source_index]
        P, Z = prep.points_m, self.a["Z"][sel].astype(np.float64)
        T_world_tmpl = weighted_rigid_fit(Z, P, np.ones(len(Z)))
        noise = make_T(
            Rotation.from_rotvec(
                [
                    rng.normal(0, c.warm_tilt_rad),
                    rng.normal(0, c.warm_tilt_rad),
                    rng.uniform(-c.warm_yaw_rad, c.warm_yaw_rad),
                ]
            ).as_matrix(),
            # Shift in normalised units: a partial view's centroid sits a centimetre or two off the template's.
            rng.normal(0, c.warm_shift_m / self.template.scale_m, 3),
        )
        T_world_norm = T_world_tmpl @ self.T_tmpl_norm @ noise  # the warm start, in normalised units
        T_norm_world = np.linalg.inv(T_world_norm)  # includes the template scale: not a rigid inverse
        Pn = P @ T_norm_world[:3, :3].T + T_norm_world[:3, 3]
        Zn = (Z - self.template.center_m) / self.template.scale_m
        obs = 2 * frame + main
        Nn = None
        if self.normals:  # each point's own camera; rotated only into the normalised frame: the scale divided out
            cams_sel = self.a["cam"][sel].astype(int)
            normals = estimate_normals(P, self.a["T_world_cam"][2 * frame + cams_sel][:, :3, 3])
            Nn = normals @ (T_norm_world[:3, :3] * self.template.scale_m).T
        T_cam_norm = invert_T(self.a["T_world_cam"][obs]) @ T_world_norm
        uv = self.a["uv"][sel].astype(np.float32)
        uv[self.a["cam"][sel] != main] = np.nan
        mask_dist = self._mask_dist(obs)
        inside = np.argwhere(mask_dist == 0)[:, ::-1].astype(np.float32)
        fill = (
            inside[rng.choice(len(inside), c.fill_samples, replace=len(inside) < c.fill_samples)]
            if len(inside)
            else np.zeros((c.fill_samples, 2), np.float32)
        )
        t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32).unsqueeze(0)  # noqa: E731
        v = View(
            t(Pn),
            t(Zn),
            t(self.a["K"][obs]),
            t(T_cam_norm),
            t(uv),
            t(mask_dist),
            t(fill),
            float(self.w),
            self.kp_idx,
            t(self.a["kp_uv"][obs]),
            None if Nn is None else t(Nn),
        )
        return v, Z

    def pair(self, rng: np.random.Generator) -> tuple[View, View, torch.Tensor]:
        s, t = rng.choice(self.usable, 2, replace=False)
        vs, Zs = self.view(int(s), rng)
        vt, Zt = self.view(int(t), rng)
        d, j = cKDTree(Zt).query(Zs, distance_upper_bound=self.cfg.pair_radius_m)
        ok = np.isfinite(d)
        pairs = np.full((len(Zs), 2), -1, np.int64)
        pairs[ok] = np.stack([np.flatnonzero(ok), j[ok]], 1)
        return vs, vt, torch.as_tensor(pairs).unsqueeze(0)


def stack_views(views: list[View]) -> View:
    fields: Iterator[Any] = (  # tensors, and image_width (a float), kp_idx and absent normals from the first view
        getattr(views[0], f)
        if f in ("image_width", "kp_idx") or getattr(views[0], f) is None
        else torch.cat([getattr(v, f) for v in views])
        for f in View._fields
    )
    return View(*fields)


def template_edges(P_ref: torch.Tensor, k: int = 8) -> torch.Tensor:
    d = torch.cdist(P_ref, P_ref)
    nn = d.topk(k + 1, largest=False).indices[:, 1:]
    i = torch.arange(len(P_ref)).unsqueeze(1).expand_as(nn)
    return torch.stack([i.reshape(-1), nn.reshape(-1)], 1)
