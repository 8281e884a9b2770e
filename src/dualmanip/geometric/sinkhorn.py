"""Sinkhorn normalisation of a similarity matrix into a soft assignment ``A`` (N observed x M template).

Two forms, one semantics:

* :func:`log_sinkhorn` — log-domain, numerically safe at any temperature; used for training.
* :func:`scaling_sinkhorn` — the classic scaling (exp-kernel) form, ~8x cheaper on CPU; used at inference.

Both add a *dustbin* row and column (SuperGlue-style) with a learned score: an observed point may match
nothing (noise, a stray pixel from a neighbour) and a template point may be unobserved (the far side of a
single-view cloud). Without it, balanced Sinkhorn must spread every template point's mass over the
observation, which drags partial views toward the unseen side — measured in ``dualmanip corr-eval
--sinkhorn balanced``. Rows of the returned ``A`` sum to ≤ 1; the missing mass is the dustbin share,
a per-point confidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from dualmanip.geometric.blas import one_blas_thread


def _marginals(n: int, m: int, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    norm = -math.log(n + m)
    log_a = torch.cat(
        [
            torch.full((n,), norm, device=device, dtype=dtype),
            torch.tensor([math.log(m) + norm], device=device, dtype=dtype),
        ]
    )
    log_b = torch.cat(
        [
            torch.full((m,), norm, device=device, dtype=dtype),
            torch.tensor([math.log(n) + norm], device=device, dtype=dtype),
        ]
    )
    return log_a, log_b


def _augment(scores: torch.Tensor, dustbin: torch.Tensor) -> torch.Tensor:
    b, n, m = scores.shape
    col = dustbin.expand(b, n, 1)
    row = dustbin.expand(b, 1, m + 1)
    return torch.cat([torch.cat([scores, col], dim=2), row], dim=1)


def log_sinkhorn(
    scores: torch.Tensor,
    dustbin: torch.Tensor,
    iterations: int = 20,
    *,
    balanced: bool = False,
    grad_iterations: int | None = None,
) -> torch.Tensor:
    """Soft assignment from (B, N, M) scores (already divided by the temperature).

    Returns (B, N, M) with rows summing to ≤ 1 (dustbin mass dropped). ``balanced=True`` skips the dustbin
    (rows and columns then carry equal mass) — kept for the measurement that justifies the dustbin.
    ``grad_iterations``: backpropagate through only the last few iterations (the earlier ones run without
    autograd from the detached scores) — a truncated-unrolling approximation of the fixed point's gradient
    that cuts training cost several-fold.
    """
    b, n, m = scores.shape
    if balanced:
        log_a = torch.full((n,), -math.log(n), device=scores.device, dtype=scores.dtype)
        log_b = torch.full((m,), -math.log(m), device=scores.device, dtype=scores.dtype)
        z = scores
    else:
        log_a, log_b = _marginals(n, m, scores.device, scores.dtype)
        z = _augment(scores, dustbin)
    u = torch.zeros_like(log_a).expand(b, -1).clone()
    v = torch.zeros_like(log_b).expand(b, -1).clone()
    k = iterations if grad_iterations is None else min(grad_iterations, iterations)
    with torch.no_grad():
        zd = z.detach()
        for _ in range(iterations - k):
            u = log_a - torch.logsumexp(zd + v.unsqueeze(1), dim=2)
            v = log_b - torch.logsumexp(zd + u.unsqueeze(2), dim=1)
    for _ in range(k):
        u = log_a - torch.logsumexp(z + v.unsqueeze(1), dim=2)
        v = log_b - torch.logsumexp(z + u.unsqueeze(2), dim=1)
    logp = z + u.unsqueeze(2) + v.unsqueeze(1)
    if balanced:
        return torch.exp(logp) * n
    return torch.exp(logp[:, :n, :m] + math.log(n + m))


def scaling_sinkhorn(
    scores: torch.Tensor,
    dustbin: torch.Tensor,
    iterations: int = 20,
    *,
    balanced: bool = False,
    grad_iterations: int | None = None,
    overwrite_scores: bool = False,
) -> torch.Tensor:
    """The same fixed point as :func:`log_sinkhorn` by alternating scalings of ``exp(scores - max)``.

    ``overwrite_scores``: at inference (no autograd) with the dustbin, ``scores`` may be reused as the
    output's storage (for a caller whose scores are a temporary)."""
    b, n, m = scores.shape
    inference = not torch.is_grad_enabled()  # then K is built and scaled in place: no 4 MB temporaries
    if inference and not balanced:
        return _scaling_dustbin(scores, dustbin, iterations, overwrite_scores)
    z = scores if balanced else _augment(scores, dustbin)
    if inference:
        K = (z.clone() if balanced else z).sub_(z.amax(dim=(1, 2), keepdim=True)).exp_()
    else:
        K = torch.exp(z - z.amax(dim=(1, 2), keepdim=True))
    if balanced:
        a = torch.full((b, n), 1.0 / n, dtype=scores.dtype, device=scores.device)
        bb = torch.full((b, m), 1.0 / m, dtype=scores.dtype, device=scores.device)
    else:
        log_a, log_b = _marginals(n, m, scores.device, scores.dtype)
        a, bb = torch.exp(log_a).expand(b, -1), torch.exp(log_b).expand(b, -1)
    v = torch.ones_like(bb)
    tiny = torch.finfo(scores.dtype).tiny
    k = iterations if grad_iterations is None else min(grad_iterations, iterations)
    with torch.no_grad():
        Kd = K.detach()
        for _ in range(iterations - k):
            u = a / (torch.bmm(Kd, v.unsqueeze(2)).squeeze(2) + tiny)
            v = bb / (torch.bmm(Kd.transpose(1, 2), u.unsqueeze(2)).squeeze(2) + tiny)
    u = a / (torch.bmm(K, v.unsqueeze(2)).squeeze(2) + tiny)
    for _ in range(k):
        u = a / (torch.bmm(K, v.unsqueeze(2)).squeeze(2) + tiny)
        v = bb / (torch.bmm(K.transpose(1, 2), u.unsqueeze(2)).squeeze(2) + tiny)
    scale = n if balanced else n + m
    if inference:
        P = K.mul_((u * scale).unsqueeze(2)).mul_(v.unsqueeze(1))
        return P if balanced else P[:, :n, :m]
    P = u.unsqueeze(2) * K * v.unsqueeze(1)
    return P * scale if balanced else P[:, :n, :m] * scale


LOG2_E = 1.0 / math.log(2.0)


@dataclass(frozen=True)
class ScaledKernel:
    """A dustbin Sinkhorn's assignment at inference, kept factored: ``A = diag(u) K diag(v)`` (B, N, M), the
    kernel ``K`` scaled by the row and column scalings (``u`` includes the marginals' ``N + M``). A caller that
    needs only products with ``A`` (its row sums, ``Â P``) gets them from one narrow product with ``K``
    (:meth:`normalised_products`) and never writes ``A`` out: forming it is two more passes over the (N, M) kernel
    (0.6 ms at 1024 x 1024 on this 2-core machine, a sixth of the Sinkhorn)."""

    K: torch.Tensor  # (B, N, M)
    u: torch.Tensor  # (B, N)
    v: torch.Tensor  # (B, M)

    def normalised_products(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``Â P`` (B, N, c) for the row-normalised assignment ``Â`` (each row of ``A`` over its sum: the dustbin's
        share dropped), and the row sums ``A 1`` (B, N), each observed point's matched mass, from one product with
        the kernel: ``K [P v, v]``, whose last column is ``K v`` (so ``A 1 = u K v``) — no pass over ``K`` for the
        mass, none to form ``A``."""
        v = self.v.unsqueeze(2)
        KP = _narrow_bmm(self.K, torch.cat([P * v, v], dim=2))
        mass = self.u * KP[..., -1]
        return KP[..., :-1] * (self.u / mass.clamp_min(1e-12)).unsqueeze(2), mass

    def dense(self, *, in_place: bool = False) -> torch.Tensor:
        """(B, N, M) ``A`` itself; ``in_place``: written over ``K`` (which this object then no longer holds)."""
        out = self.K if in_place else self.K.clone()
        return out.mul_(self.u.unsqueeze(2)).mul_(self.v.unsqueeze(1))


def dustbin_scalings(K: torch.Tensor, kd: torch.Tensor, iterations: int) -> ScaledKernel:
    """:func:`scaling_sinkhorn`'s iterations with a dustbin, at inference, on the kernel ``K = exp(scores −
    shift)`` (B, N, M) and ``kd = exp(dustbin − shift)`` (B, 1), for any ``shift`` (the fixed point does not
    depend on it; it only keeps the exponentials in range). The augmented (N+1, M+1) kernel is never built:
    its dustbin row and column are the one constant ``kd``, so their products are sums, ``K_aug v = [K v_m +
    kd v_d ; kd (Σ v_m + v_d)]``. A frame costs two mat-vecs per iteration. The iterations run in NumPy on the
    tensors' memory (CPU), without torch's per-operation overhead on the (B, N) vectors (about 50 small operations
    a frame; measured at 1024 x 1024: 0.75 ms against 1.3 ms in torch, of which the mat-vecs take 0.65)."""
    b, n, m = K.shape
    Kn, kdn = K.detach().numpy(), kd.detach().numpy()
    dt = Kn.dtype.type
    a_n, a_d, b_m, b_d = dt(1 / (n + m)), dt(m / (n + m)), dt(1 / (n + m)), dt(n / (n + m))  # `_marginals`
    tiny = np.finfo(Kn.dtype).tiny
    v_m, v_d = np.ones((b, m), Kn.dtype), np.ones((b, 1), Kn.dtype)

    def row_scaling(v_m: np.ndarray, v_d: np.ndarray) -> np.ndarray:
        return a_n / (np.matmul(Kn, v_m[:, :, None])[:, :, 0] + kdn * v_d + tiny)

    # Each iteration scales rows, then columns; the rows' scaling opens the next one (and is the result's
    # after the last), so every mat-vec is done once.
    with one_blas_thread():
        u_n = row_scaling(v_m, v_d)
        for i in range(iterations):
            u_d = a_d / (kdn * (v_m.sum(1, keepdims=True) + v_d) + tiny)
            v_m = b_m / (np.matmul(u_n[:, None, :], Kn)[:, 0] + kdn * u_d + tiny)
            v_d = b_d / (kdn * (u_n.sum(1, keepdims=True) + u_d) + tiny)
            if i + 1 < iterations:
                u_n = row_scaling(v_m, v_d)
    return ScaledKernel(K, torch.from_numpy(u_n * dt(n + m)), torch.from_numpy(v_m))


def _scaling_dustbin(scores: torch.Tensor, dustbin: torch.Tensor, iterations: int, overwrite: bool) -> torch.Tensor:
    """:func:`scaling_sinkhorn` with a dustbin, at inference (:func:`dustbin_scalings`). With ``overwrite`` the
    scores' storage becomes the returned assignment: a frame then costs one pass to exponentiate, two mat-vecs
    per iteration and two passes to scale, with no (N, M) temporary."""
    b = scores.shape[0]
    shift = torch.maximum(scores.amax(dim=(1, 2)), dustbin.detach()).view(b, 1, 1)
    # exp(x) as 2^(x log2 e): torch's exp2 kernel is about twice as fast as its exp on this CPU (1024 x 1024, 2
    # threads: 0.50 against 0.89 ms), and the extra scaling pass costs 0.05 ms. Relative difference 2e-6.
    K = (scores.sub_(shift) if overwrite else scores - shift).mul_(LOG2_E).exp2_()  # (B, N, M)
    kd = torch.exp(dustbin.detach() - shift).view(b, 1)  # (B, 1): every dustbin entry of the kernel
    return dustbin_scalings(K, kd, iterations).dense(in_place=True)


def _matvec(K: torch.Tensor, v: torch.Tensor, *, transpose: bool = False) -> torch.Tensor:
    """``K v`` (or ``Kᵀ v``) for a (B, N, M) kernel and (B, M) (or (B, N)) vectors, at inference. On the CPU through
    NumPy's BLAS, which shares the tensors' memory: measured at 1024 x 1024 on 2 cores, 0.05 ms a product against
    0.10-0.12 ms for torch's ``bmm``, and for a batch of 8 (the heading search) 0.6 ms against 6.5 ms (25 ms
    transposed). In a whole one-hypothesis frame the saving is within noise (paired on the snake's frames: 22.5
    against 22.6 ms); in a search it is most of the Sinkhorn's cost. Run under
    :func:`~dualmanip.geometric.blas.one_blas_thread`."""
    if K.device.type != "cpu":
        return torch.bmm(K.transpose(1, 2) if transpose else K, v.unsqueeze(2)).squeeze(2)
    Kn, vn = K.detach().numpy(), v.detach().numpy()
    out = np.matmul(vn[:, None, :], Kn)[:, 0] if transpose else np.matmul(Kn, vn[:, :, None])[:, :, 0]
    return torch.from_numpy(out)


def _narrow_bmm(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for a ``B`` (K, M, c) of a few columns, with B zero-padded to 16: torch's CPU kernel for 3-8 columns
    is slow (measured at 1024 x 1024, 2 threads: 0.74-0.87 ms, against 0.32 ms padded; 16 columns: 0.30 ms)."""
    c = B.shape[2]
    if c >= 16:
        return A @ B
    return torch.bmm(A, torch.nn.functional.pad(B, (0, 16 - c)))[..., :c]
