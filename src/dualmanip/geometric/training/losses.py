"""The paper's training objective, term by term, with its weights.

``L = λ_pair L_pair + λ_geo L_geo + λ_proj L_proj + λ_reg L_reg`` with
``L_geo = λ_cd/2 Σ_r CD(X_r, P̂_ref_r) + λ_3D/2 Σ_r ρ(X_r, P_r)``,
``L_proj = λ_kp L_kp + λ_rep L_rep + λ_mask L_mask + λ_fill L_fill``,
``L_reg`` = deformation size + ARAP + anti-collapse; ρ = SmoothL1.

Units: 3-D terms are in the normalised object frame (template RMS radius = 1), image terms in
pixels / image width. Pair correspondences come from the simulator's exact material coordinates (they
stand in for the paper's MARCO pseudo-labels). ``lambda_canon`` adds a direct canonical-coordinate term
that exact labels make possible; it is 0 for the paper's objective and on by default here — the flag is
recorded in every checkpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch.nn.functional import smooth_l1_loss

from dualmanip.geometric.network import CorrOutput


@dataclass(frozen=True)
class LossWeights:
    pair: float = 100.0
    cd: float = 10.0
    three_d: float = 100.0
    kp: float = 10.0
    rep: float = 10.0
    mask: float = 60.0
    fill: float = 2.0
    geo: float = 1.0
    proj: float = 1.0
    reg: float = 1.0
    canon: float = 100.0  # not in the paper: exact-label canonical term (0 = the paper's objective)
    smooth_l1_beta: float = 0.05

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


class View(NamedTuple):
    """One observation's supervision, all batched (B, …) and in the normalised frame where 3-D.

    ``P`` observed points (B, N, 3); ``Z_gt`` their material coordinates (B, N, 3); ``K`` (B, 3, 3) and
    ``T_cam_norm`` (B, 4, 4) project normalised points to the main camera's pixels; ``uv`` (B, N, 2)
    pixels of the points (NaN rows where a point came from the other camera); ``mask_dist`` (B, H, W)
    distance (px) to the object mask, 0 inside; ``mask_uv`` (B, S, 2) sampled mask pixels (for fill);
    ``image_width`` pixels; ``kp_idx`` (K,) template keypoint indices with ``kp_uv`` (B, K, 2) their
    true pixels (NaN when occluded); ``normals`` (B, N, 3) the observed points' estimated normals, turned toward
    their cameras (:mod:`.normals`), for a network that takes them.
    """

    P: torch.Tensor
    Z_gt: torch.Tensor
    K: torch.Tensor
    T_cam_norm: torch.Tensor
    uv: torch.Tensor
    mask_dist: torch.Tensor
    mask_uv: torch.Tensor
    image_width: float
    kp_idx: torch.Tensor
    kp_uv: torch.Tensor
    normals: torch.Tensor | None = None


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Bidirectional mean nearest-neighbour distance between (B, N, 3) and (B, M, 3)."""
    d = torch.cdist(a, b)
    return d.min(dim=2).values.mean() + d.min(dim=1).values.mean()


def project(points: torch.Tensor, K: torch.Tensor, T_cam: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) → (B, N, 2) pixels."""
    pc = points @ T_cam[:, :3, :3].transpose(1, 2) + T_cam[:, :3, 3].unsqueeze(1)
    uvw = pc @ K.transpose(1, 2)
    return uvw[..., :2] / uvw[..., 2:3].clamp(min=1e-4)


def _sample_field(field: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup of (B, H, W) at (B, N, 2) pixel coordinates (outside → border value)."""
    b, h, w = field.shape
    grid = torch.stack([uv[..., 0] / (w - 1) * 2 - 1, uv[..., 1] / (h - 1) * 2 - 1], dim=-1).unsqueeze(1)
    out = torch.nn.functional.grid_sample(field.unsqueeze(1), grid, align_corners=True, padding_mode="border")
    return out[:, 0, 0]


def loss_pair(Z_s: torch.Tensor, Z_t: torch.Tensor, pairs: torch.Tensor, beta: float) -> torch.Tensor:
    """ρ(Z_s^i, Z_t^j) over matched pairs; ``pairs`` (B, P, 2) indices (-1 = padding)."""
    valid = pairs[..., 0] >= 0
    if not valid.any():
        return Z_s.sum() * 0
    i, j = pairs[..., 0].clamp(min=0), pairs[..., 1].clamp(min=0)
    zs = torch.gather(Z_s, 1, i.unsqueeze(2).expand(-1, -1, 3))
    zt = torch.gather(Z_t, 1, j.unsqueeze(2).expand(-1, -1, 3))
    return smooth_l1_loss(zs[valid], zt[valid], beta=beta)


def loss_proj(out: CorrOutput, v: View, w: LossWeights) -> dict[str, torch.Tensor]:
    scale = 1.0 / v.image_width
    terms: dict[str, torch.Tensor] = {}
    kp_pred = project(out.P_hat[:, v.kp_idx], v.K, v.T_cam_norm)
    ok = torch.isfinite(v.kp_uv).all(dim=-1)
    terms["kp"] = (kp_pred - v.kp_uv.nan_to_num()).norm(dim=-1)[ok].mean() * scale if ok.any() else out.X.sum() * 0
    uv_pred = project(out.X, v.K, v.T_cam_norm)
    ok = torch.isfinite(v.uv).all(dim=-1)
    terms["rep"] = (uv_pred - v.uv.nan_to_num()).norm(dim=-1)[ok].mean() * scale if ok.any() else out.X.sum() * 0
    uv_hat = project(out.P_hat, v.K, v.T_cam_norm)
    terms["mask"] = _sample_field(v.mask_dist, uv_hat).mean() * scale
    d = torch.cdist(v.mask_uv, uv_hat).min(dim=2).values
    terms["fill"] = d.mean() * scale
    return terms


def arap(P_ref: torch.Tensor, delta: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Edge-length preservation on the template's k-NN graph; ``edges`` (E, 2)."""
    a, b = edges[:, 0], edges[:, 1]
    rest = (P_ref[:, a] - P_ref[:, b]).norm(dim=-1)
    new = ((P_ref + delta)[:, a] - (P_ref + delta)[:, b]).norm(dim=-1)
    return ((new - rest) ** 2).mean()


def anti_collapse(A: torch.Tensor) -> torch.Tensor:
    """Penalise template points that absorb many observed points (column mass above its fair share)."""
    n, m = A.shape[1], A.shape[2]
    col = A.sum(dim=1) * (m / n)
    return torch.relu(col - 2.0).pow(2).mean()


def view_losses(
    out: CorrOutput, v: View, P_ref: torch.Tensor, edges: torch.Tensor, w: LossWeights
) -> dict[str, torch.Tensor]:
    terms = {
        "cd": chamfer(out.X, out.P_hat),
        "three_d": smooth_l1_loss(out.X, v.P, beta=w.smooth_l1_beta),
        "canon": smooth_l1_loss(out.Z, v.Z_gt, beta=w.smooth_l1_beta),
        "deform": out.delta.pow(2).sum(-1).mean(),
        "arap": arap(P_ref, out.delta, edges),
        "collapse": anti_collapse(out.A),
    }
    terms.update(loss_proj(out, v, w))
    return terms


def total_loss(
    out_s: CorrOutput,
    out_t: CorrOutput,
    v_s: View,
    v_t: View,
    pairs: torch.Tensor,
    P_ref: torch.Tensor,
    edges: torch.Tensor,
    w: LossWeights,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The full objective for a batch of observation pairs; returns (loss, per-term floats)."""
    ts, tt = view_losses(out_s, v_s, P_ref, edges, w), view_losses(out_t, v_t, P_ref, edges, w)
    both = {k: ts[k] + tt[k] for k in ts}
    pair = loss_pair(out_s.Z, out_t.Z, pairs, w.smooth_l1_beta)
    geo = w.cd / 2 * both["cd"] + w.three_d / 2 * both["three_d"]
    proj = w.kp * both["kp"] + w.rep * both["rep"] + w.mask * both["mask"] + w.fill * both["fill"]
    reg = both["deform"] + both["arap"] + both["collapse"]
    loss = w.pair * pair + w.geo * geo + w.proj * proj + w.reg * reg + w.canon / 2 * both["canon"]
    logs = {"loss": loss, "pair": pair, "geo": geo, "proj": proj, "reg": reg, **both}
    return loss, {k: float(v.detach()) for k, v in logs.items()}
