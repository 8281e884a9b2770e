"""The shape-adaptive correspondence network (paper, "Shape-Adaptive Point Correspondence").

A Siamese point encoder embeds the template ``P_ref`` (M, 3) and the observation ``P_t`` (N, 3) into
ℓ2-normalised per-point features; Sinkhorn turns ``F_t F_refᵀ / τ`` into the soft assignment ``A_t``
(N, M); a deformation head predicts ``ΔP_ref`` (M, 3) from template features and the observation's global
feature; the rigid part ``(R_t, τ_t)`` is the closed-form weighted Procrustes fit of the canonical
coordinates ``Z_t = A_t P_ref`` to ``P_t``. Then, exactly as in the paper,
``P̂_ref = (P_ref + ΔP_ref) R_tᵀ + τ_t`` and ``X_t = A_t P̂_ref``.

Coordinates are *normalised*: the template is centred and scaled to unit RMS radius, and the observation
is expressed in the same frame after undoing a warm-start pose (the previous frame's estimate, or one of
several yaw hypotheses at the first frame). Rows of ``A_t`` are renormalised before ``X_t = A_t P̂_ref``
so the dustbin share does not shrink coordinates toward the origin.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple, cast

import numpy as np
import torch
from torch import nn

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.sinkhorn import LOG2_E, ScaledKernel, dustbin_scalings, log_sinkhorn, scaling_sinkhorn


@dataclass(frozen=True)
class NetConfig:
    width: int = 64
    feature_dim: int = 64
    knn: int = 16
    temperature: float = 0.05
    train_iterations: int = 10
    train_grad_iterations: int = 3  # backpropagate through the last 3 Sinkhorn iterations only
    infer_iterations: int = 15
    # Oriented surface normals as input beside the coordinates (see :mod:`.normals`): the template's own, the
    # observation's estimated and turned toward the camera that saw each point. Off: coordinates only.
    normals: bool = False

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _mlp(*sizes: int, last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def knn_indices(points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, k) indices of each point's k nearest neighbours (itself included).

    A k-d tree (pykdtree: 0.85 ms for 1024 points here, SciPy's cKDTree 2.2 ms, a dense ``cdist`` + ``topk``
    3.5 ms) — the same neighbours; the indices carry no gradient either way."""
    from pykdtree.kdtree import KDTree

    pts = np.ascontiguousarray(points.detach().cpu().numpy())
    idx = np.stack([KDTree(p).query(p, k=k)[1] for p in pts]).astype(np.int64)
    return torch.as_tensor(idx, device=points.device)


def _local_max(feat: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Max of each point's neighbours' features: (B, N, C) features, (B, N, k) indices → (B, N, C).

    Rows are picked with ``index_select`` on the flattened batch (whole C-vectors copied at once), ~8x
    faster on CPU than ``gather`` with an index expanded over the channels; gradients are the same."""
    b, n, c = feat.shape
    k = idx.shape[2]
    offset = (torch.arange(b, device=idx.device) * n).view(b, 1, 1)
    rows = feat.reshape(b * n, c).index_select(0, (idx + offset).reshape(-1))
    return rows.reshape(b, n, k, c).amax(dim=2)


class PointEncoder(nn.Module):
    """Per-point MLPs with two rounds of k-NN max-pooling and a global max-pooled context."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        w = cfg.width
        self.k = cfg.knn
        self.normals = cfg.normals
        self.stem = _mlp(6 if cfg.normals else 3, w, w)
        self.mix1 = _mlp(2 * w, w)
        self.mix2 = _mlp(2 * w, 2 * w)
        self.head = _mlp(2 * w + 2 * w + w, 2 * w, cfg.feature_dim, last_act=False)

    def neighbourhood(self, n_points: int) -> int:
        """The k-NN size for a cloud of ``n_points``: it scales with the point count (``knn`` is for 1024
        points) so a cloud of any density sees the same physical neighbourhood — training runs on 512-point
        subsets."""
        return max(4, round(self.k * n_points / 1024))

    def forward(
        self, points: torch.Tensor, normals: torch.Tensor | None = None, neighbours: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) points (and their (B, N, 3) unit normals when the config asks for them) → (features
        (B, N, d) unit-norm, global (B, 2w)).

        ``neighbours``: the points' (B or 1, N, ≥ k) nearest-neighbour indices, nearest first (k:
        :meth:`neighbourhood`), when the caller has them. A similarity transform keeps them, so the tracker
        queries them once per frame in the world, not once per warm-start hypothesis."""
        if neighbours is None:
            idx = knn_indices(points, self.neighbourhood(points.shape[1]))
        else:
            idx = neighbours[..., : self.neighbourhood(points.shape[1])].expand(points.shape[0], -1, -1)
        if self.normals != (normals is not None):
            raise InvalidInputError(f"this encoder {'needs' if self.normals else 'takes no'} normals")
        h1 = self.stem(points if normals is None else torch.cat([points, normals], dim=2))
        h2 = self.mix1(torch.cat([h1, _local_max(h1, idx)], dim=2))
        h3 = self.mix2(torch.cat([h2, _local_max(h2, idx)], dim=2))
        g = h3.amax(dim=1)
        if torch.is_grad_enabled():
            f = self.head(torch.cat([h3, g.unsqueeze(1).expand_as(h3), h1], dim=2))
        else:
            # The same first head layer on [h3, g, h1] with its global-feature share computed once per cloud
            # instead of once per point (a third fewer multiply-adds at inference; no (N, 5w) concatenation).
            first = cast(nn.Linear, self.head[0])
            W, c3 = first.weight, h3.shape[2]
            pre = h3 @ W[:, :c3].T + h1 @ W[:, 2 * c3 :].T + (g @ W[:, c3 : 2 * c3].T + first.bias).unsqueeze(1)
            f = self.head[1:](pre)
        return nn.functional.normalize(f, dim=2), g


class CorrOutput(NamedTuple):
    A: torch.Tensor  # (B, N, M) soft assignment, rows ≤ 1
    confidence: torch.Tensor  # (B, N) row mass (1 - dustbin share)
    Z: torch.Tensor  # (B, N, 3) canonical coordinates A P_ref (rows renormalised)
    R: torch.Tensor  # (B, 3, 3)
    t: torch.Tensor  # (B, 3)
    delta: torch.Tensor  # (B, M, 3) ΔP_ref
    P_hat: torch.Tensor  # (B, M, 3) adapted template
    X: torch.Tensor  # (B, N, 3) A P̂_ref


def weighted_procrustes(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """R, t minimising Σ w_i |R src_i + t − dst_i|² (Kabsch with weights); shapes (B,N,3),(B,N,3),(B,N)."""
    w = w / (w.sum(dim=1, keepdim=True) + 1e-9)
    mu_s = (w.unsqueeze(2) * src).sum(1)
    mu_d = (w.unsqueeze(2) * dst).sum(1)
    H = ((src - mu_s.unsqueeze(1)) * w.unsqueeze(2)).transpose(1, 2) @ (dst - mu_d.unsqueeze(1))
    U, _, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vt.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    R = Vt.transpose(1, 2) @ D @ U.transpose(1, 2)
    t = mu_d - (R @ mu_s.unsqueeze(2)).squeeze(2)
    return R, t


class CorrespondenceNet(nn.Module):
    def __init__(self, cfg: NetConfig = NetConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = PointEncoder(cfg)
        w = cfg.width
        self.deform = _mlp(cfg.feature_dim + 2 * w + 3, 2 * w, w, 3, last_act=False)
        self.dustbin = nn.Parameter(torch.tensor(1.0))
        nn.init.zeros_(cast(nn.Linear, self.deform[-1]).weight)  # last_act=False: the last layer is the Linear
        nn.init.zeros_(cast(nn.Linear, self.deform[-1]).bias)

    def encode(
        self, points: torch.Tensor, normals: torch.Tensor | None = None, neighbours: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(points, normals, neighbours)

    def assign(
        self, F_obs: torch.Tensor, F_ref: torch.Tensor, *, log_domain: bool, iterations: int, balanced: bool = False
    ) -> torch.Tensor:
        scores = (F_obs / self.cfg.temperature) @ F_ref.transpose(1, 2)  # no (N, M) temporary for the division
        grad_it = self.cfg.train_grad_iterations if self.training else None
        if log_domain:
            return log_sinkhorn(scores, self.dustbin, iterations, balanced=balanced, grad_iterations=grad_it)
        return scaling_sinkhorn(
            scores, self.dustbin, iterations, balanced=balanced, grad_iterations=grad_it, overwrite_scores=True
        )

    def _inference_shift(self) -> float:
        """The exponentials' shift at inference: the features are unit vectors, so no score exceeds 1 / temperature;
        that bound, or the dustbin's score if larger."""
        return max(1.0 / self.cfg.temperature, float(self.dustbin.detach()))

    def inference_reference(self, F_ref: torch.Tensor) -> torch.Tensor:
        """(B, M, d + 1) the template's side of :meth:`assign_scaled`'s score product, ``[c F_ref, −s]`` (c: the
        temperature's and the base-2 conversion's scale; s: the shift in base 2): once per object."""
        c = LOG2_E / self.cfg.temperature
        shift = F_ref.new_full((*F_ref.shape[:2], 1), -self._inference_shift() * LOG2_E)
        return torch.cat([F_ref * c, shift], dim=2)

    def assign_scaled(self, F_obs: torch.Tensor, reference: torch.Tensor, *, iterations: int) -> ScaledKernel:
        """The assignment at inference (scaling form, with the dustbin), factored (:class:`ScaledKernel`): the same
        fixed point as :meth:`assign`, for ``reference`` = :meth:`inference_reference` of the template's features.
        The shift (:meth:`_inference_shift`) needs no pass over the scores for their maximum, and it and the
        base-2 conversion ride in the score product as one more feature column (``[F_obs, 1] · [c F_ref, −s]``),
        so the kernel is one product and one exp2 pass. Measured at 1024 x 1024 on 2 threads: 1.1 ms, against
        1.4-1.7 ms for the product, maximum, shift and scaling passes."""
        b, n, _ = F_obs.shape
        left = torch.cat([F_obs, F_obs.new_ones((b, n, 1))], dim=2)
        K = torch.bmm(left, reference.transpose(1, 2)).exp2_()  # exp(scores − shift)
        kd = torch.exp(self.dustbin.detach() - self._inference_shift()).expand(b).reshape(b, 1)
        return dustbin_scalings(K, kd, iterations)

    def forward(
        self,
        P_ref: torch.Tensor,
        P_obs: torch.Tensor,
        *,
        ref_features: tuple[torch.Tensor, torch.Tensor] | None = None,
        ref_normals: torch.Tensor | None = None,
        obs_normals: torch.Tensor | None = None,
        log_domain: bool = True,
        iterations: int | None = None,
        balanced: bool = False,
        with_deformation: bool = True,
    ) -> CorrOutput:
        """``P_ref`` (B, M, 3) and ``P_obs`` (B, N, 3), normalised; ``ref_features`` = cached encode(P_ref); the
        normals (same shapes, same frame) when ``cfg.normals``."""
        F_ref, _ = ref_features if ref_features is not None else self.encode(P_ref, ref_normals)
        F_obs, g_obs = self.encode(P_obs, obs_normals)
        it = iterations or (self.cfg.train_iterations if self.training else self.cfg.infer_iterations)
        A = self.assign(F_obs, F_ref, log_domain=log_domain, iterations=it, balanced=balanced)
        conf = A.sum(dim=2)
        A_n = A / (conf.unsqueeze(2) + 1e-9)
        Z = A_n @ P_ref
        R, t = weighted_procrustes(Z, P_obs, conf.detach())
        if with_deformation:
            m = P_ref.shape[1]
            delta = self.deform(torch.cat([F_ref, g_obs.unsqueeze(1).expand(-1, m, -1), P_ref], dim=2))
        else:
            delta = torch.zeros_like(P_ref)
        P_hat = (P_ref + delta) @ R.transpose(1, 2) + t.unsqueeze(1)
        X = A_n @ P_hat
        return CorrOutput(A, conf, Z, R, t, delta, P_hat, X)
