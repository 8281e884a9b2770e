"""Non-rigid tracking of the template: an embedded deformation graph fitted frame to frame.

The correspondence network places every observed point on the template, but on a long, uniform body (the
snake's tube) its soft assignment slides along the body by a centimetre or more, and the slide changes as the
body bends (measured 2026-12-17). Geometry cannot pin a slide along a tube; the ARAP stiffness of a whole
template and the object's colour can. This module fits the template to each frame as an embedded deformation
graph (Sumner et al., 2007): ``K`` nodes spread over the template by farthest-point sampling, each with a rigid
motion; every template point moves by the weighted blend of its nearest nodes' motions. Each Gauss-Newton step
minimises

* point-to-plane distances of the observed points to the deformed template (normals must agree),
* point-to-point distances of the observed points to the network's estimate of where they lie on the template
  (its canonical coordinates, weighted by assignment mass): the coarse correspondence, which keeps the fit
  from drifting and settles it at the grasp,
* point-to-point distances in colour-augmented space to the template points whose colour was captured at the
  grasp (``[x, colour_scale_m · chroma]``): a colour band can only match the same band, which pins the slide,
* the rigidity term: neighbouring nodes must agree on where each other's centre goes (as rigid as possible).

The template's colours are not part of the checkpoint: they are read off the grasp's own frame, from the
observed points next to the fitted template (a robot has that frame's RGB). So the colour term measures
consistency with the grasp's frame, which is what transfer needs. Without colour (``chroma=None``) the
colour term is dropped and the fit is depth-only.

Contacts are anchored once per grasp (their template-frame position under the grasp's fit) and then moved
with the graph every frame, seen or not. The normal equations have 6K unknowns; each observed point's rows touch
four nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.spatial.transform import Rotation

from dualmanip.errors import InvalidInputError
from dualmanip.geometric.blas import one_blas_thread
from dualmanip.geometric.deform_kernels import add_dense_rows, add_point_rows, blend, skin
from dualmanip.geometric.template import farthest_point_indices
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class DeformConfig:
    # Graph nodes over the template (the snake's 40 cm: one per 1.7 cm). 16 nodes on the dev episodes below
    # (single-change / continuous, median / p90 mm): 5.7 / 13.7 and 6.1 / 14.0, against 4.7 / 12.0 and 5.8 / 12.8.
    nodes: int = 24
    skin_neighbours: int = 4  # nodes that move each template point
    graph_neighbours: int = 4  # rigidity edges per node
    grasp_correspondence_iterations: int = 5  # at the grasp: the network's correspondences and rigidity only …
    grasp_iterations: int = 5  # … then with the surface term too
    # Per frame, from the last frame's fit: `iterations` steps, and up to `max_iterations` while a step still moves
    # a node's centre more than `converged_m` (a fast drag would otherwise outrun the fit, and the colour bands
    # then lock one period off). Dev episodes as above, single-change / continuous (median / p90 mm): 2 steps
    # 6.2 / 57.6 (one episode slid 6 cm) and 6.1 / 12.7 (one step, continuous: 10.0 / 49.2); up to 6 while > 5 mm:
    # 4.7 / 12.0 and 5.8 / 12.8, 10-11 ms a frame; up to 6 while > 2 mm: 5.4 / 12.4 and 6.6 / 12.8, 25-27 ms.
    iterations: int = 2
    max_iterations: int = 6
    converged_m: float = 0.005
    # The terms' weights, chosen on six dev episodes of the snake (continuous change, seeds 100-105, not corr-eval's;
    # contact error median / p90 mm; before the colour term was limited to mismatched points and the iterations made
    # adaptive): correspondence 1.0 / colour 0 (depth only) 11.2 / 30.7; with colour 3.0:
    # 7.9 / 16.0; correspondence 0.2: 6.3 / 13.1 (0.05: 6.7 / 12.6); colour 10: 5.8 / 12.5; rigidity 30 instead
    # of 10: 6.9 / 13.5. The network's own read-out (local-rigid) on those frames: 14.2 / 35.4.
    w_plane: float = 1.0
    w_correspondence: float = 0.2
    w_colour: float = 10.0
    w_rigidity: float = 10.0
    colour_scale_m: float = 0.15  # metres per unit of chromaticity in the colour term's nearest-point search
    trim_m: float = 0.02  # surface term: observed points farther than this from the template are left out
    colour_trim_m: float = 0.04  # colour term: matches farther apart than this are left out
    colour_mismatch: float = 0.1  # colour term: chromaticity distance at which two colours differ (green-yellow: 0.33)
    min_normal_cos: float = 0.3  # surface term: normals must agree this well (no matches to the far side)
    capture_m: float = 0.005  # a template point takes the colour of an observed point this close at the grasp
    damping: float = 1e-4
    # The fit uses every `stride`-th observed point (a 1024-point cloud: 256): the graph has a few dozen nodes,
    # and a quarter of the points constrain them about as well at a quarter of the cost (all points, continuous
    # dev episodes: 6.3 / 12.0 mm, against 6.3 / 13.1 with every 4th, at the time of that comparison). Every
    # 8th: 5.9 / 13.8 and 6.8 / 13.8 mm (as for `nodes`).
    stride: int = 4


def chromaticity(rgb: np.ndarray) -> FloatArray:
    """(N, 2) red and green chromaticity r/(r+g+b), g/(r+g+b) of (N, 3) colours: brightness (shading) divided
    out, so one band reads the same lit or in shadow."""
    c = np.asarray(rgb, np.float64) + 1.0
    return (c / c.sum(axis=1, keepdims=True))[:, :2]


def _skin(x: FloatArray, nodes: KDTree, k: int) -> tuple[np.ndarray, FloatArray]:
    """The ``k`` nodes nearest to each point (N, k) and their weights (N, k), (1 − d/d_{k+1})² normalised;
    ``nodes``: a k-d tree of the nodes' rest positions. These are the node indices the compiled kernels take
    (besides the graph's edges, valid by construction), and the kernels check no bounds: an index past the nodes
    (a non-finite point's query) is refused here, once per frame, not in every kernel call."""
    d, i = nodes.query(np.ascontiguousarray(x, np.float64), k=k + 1)
    d, i = d.reshape(len(d), k + 1), i.reshape(len(i), k + 1)
    if i.size and i.max() >= nodes.n:
        raise InvalidInputError(f"a point has no nearest node among {nodes.n} (a non-finite point?)")
    w = np.maximum(0.0, 1.0 - d[:, :k] / np.maximum(d[:, k:], 1e-12)) ** 2 + 1e-9
    return i[:, :k].astype(np.int64), w / w.sum(axis=1, keepdims=True)


@dataclass(frozen=True)
class Observation:
    """One frame as the fit takes it: the prepared cloud with what the network and the cameras give per point."""

    points_m: FloatArray  # (N, 3) world
    normals: FloatArray | None  # (N, 3) unit, world (None: no normal check in the surface term)
    canonical_m: FloatArray  # (N, 3) the network's template-frame coordinates of the points
    mass: FloatArray  # (N,) their assignment mass (the correspondence term's weights)
    chroma: FloatArray | None  # (N, 2) their chromaticity (None: no colour term)


@dataclass(frozen=True)
class _Strided:
    """A frame's every `DeformConfig.stride`-th point, with its canonical coordinates' skinning."""

    obs: Observation
    nodes: np.ndarray  # (n, k) the canonical coordinates' nearest nodes
    weights: FloatArray  # (n, k) and their blend weights


@dataclass(frozen=True)
class Anchors:
    """Points (e.g. the grasp's contacts) fixed in the template's frame, moved with the graph."""

    x_tmpl_m: FloatArray  # (P, 3)
    nodes: np.ndarray  # (P, k)
    weights: FloatArray  # (P, k)


class DeformationGraph:
    """The graph of one template (built once per object) and its current fit (one per grasp)."""

    def __init__(self, points_m: FloatArray, normals: FloatArray, cfg: DeformConfig = DeformConfig()) -> None:
        self.cfg = cfg
        self.V = np.ascontiguousarray(points_m, np.float64)
        self.N = np.ascontiguousarray(normals, np.float64)
        k = min(cfg.nodes, len(self.V))
        self.g = self.V[farthest_point_indices(self.V, k)]
        self.K = k
        self._node_tree = KDTree(np.ascontiguousarray(self.g))  # the nodes' rest positions: once per object
        self.skin_nodes, self.skin_w = _skin(self.V, self._node_tree, min(cfg.skin_neighbours, k - 1))
        _, i = KDTree(self.g).query(self.g, k=min(cfg.graph_neighbours, k - 1) + 1)
        i = i.reshape(k, -1)[:, 1:]
        self.edges = np.stack([np.repeat(np.arange(k), i.shape[1]), i.ravel()], axis=1).astype(np.int64)
        self.R = np.repeat(np.eye(3)[None], k, 0)
        self.t = np.zeros((k, 3))
        self.colour: FloatArray | None = None  # (M, 2) chromaticity captured at the grasp, NaN where unseen
        # Median distance (m) of the (strided) observed points to the template at the start of the last step
        # with a surface term: the fit's residual, measured by the step's own query.
        self.last_residual_m = float("inf")

    # -- the deformation ---------------------------------------------------------------------------------
    def set_rigid(self, T_world_tmpl: FloatArray) -> None:
        """Every node at one rigid pose (the network's estimate): the start of a fit."""
        self.R = np.repeat(np.asarray(T_world_tmpl[:3, :3], np.float64)[None], self.K, 0)
        self.t = np.repeat(np.asarray(T_world_tmpl[:3, 3], np.float64)[None], self.K, 0)

    def centres(self) -> FloatArray:
        return np.einsum("kij,kj->ki", self.R, self.g) + self.t

    def deformed(self) -> tuple[FloatArray, FloatArray]:
        """The template's points (M, 3) and normals (M, 3) under the current fit (world)."""
        return skin(self.V, self.N, self.skin_nodes, self.skin_w, _real(self.R), _real(self.t))

    def _place(
        self, x: FloatArray, nodes: np.ndarray, w: FloatArray, centres: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Blended positions (n, 3) of template-frame points ``x`` and their per-node lever arms (n, k, 3)
        about the nodes' ``centres`` (:meth:`centres`), R_k (x − g_k)."""
        return blend(_real(x), _index(nodes), _real(w), _real(self.R), _real(self.g), _real(centres))

    def anchor(self, points_world_m: FloatArray) -> Anchors:
        """Fix world points (P, 3) in the template's frame under the current fit: each takes the blend of its
        nearest deformed template point, inverted exactly at the point."""
        V, _ = self.deformed()
        _, m = KDTree(V).query(np.ascontiguousarray(points_world_m, np.float64), k=1)
        nodes, w = self.skin_nodes[m], self.skin_w[m]
        Rb = (w[..., None, None] * self.R[nodes]).sum(axis=1)
        tb = (w[..., None] * self.t[nodes]).sum(axis=1)
        x = np.linalg.solve(Rb, (np.asarray(points_world_m, np.float64) - tb)[..., None])[..., 0]
        return Anchors(x, nodes, w)

    def place(self, anchors: Anchors) -> FloatArray:
        """Where the anchored points are under the current fit (P, 3), world."""
        return self._place(anchors.x_tmpl_m, anchors.nodes, anchors.weights, self.centres())[0]

    def capture_colour(self, points_m: FloatArray, chroma: FloatArray) -> None:
        """Give each template point the colour of the observed point next to it (within ``capture_m``)."""
        V, _ = self.deformed()
        d, i = KDTree(np.ascontiguousarray(points_m, np.float64)).query(V, k=1)
        self.colour = np.where((d < self.cfg.capture_m)[:, None], chroma[i], np.nan)

    def residual_m(self, points_m: FloatArray) -> float:
        """Median distance of the observed points to the deformed template (m)."""
        V, _ = self.deformed()
        return float(np.median(KDTree(V).query(np.ascontiguousarray(points_m, np.float64), k=1)[0]))

    # -- fitting -----------------------------------------------------------------------------------------
    def fit_grasp(self, T_world_tmpl: FloatArray, obs: Observation) -> None:
        """The grasp's fit: from the network's rigid pose, bent onto its correspondences, then onto the
        surface; the template's colours are captured from this frame."""
        self.colour = None
        self.refit(T_world_tmpl, obs)
        if obs.chroma is not None:
            self.capture_colour(obs.points_m, obs.chroma)

    def refit(self, T_world_tmpl: FloatArray, obs: Observation) -> None:
        """A fit from scratch (the network's rigid pose, its correspondences, then the surface and, when the
        grasp captured them, its colours) for a frame the last fit no longer explains. The anchors and the
        captured colours live in the template's frame, so they stay valid."""
        _check(obs)
        self.set_rigid(T_world_tmpl)
        f = self._strided(obs)
        with one_blas_thread():
            for _ in range(self.cfg.grasp_correspondence_iterations):
                self._step(f, surface=False)
            for _ in range(self.cfg.grasp_iterations):
                self._step(f)

    def track(self, obs: Observation) -> None:
        """This frame's fit, from the last frame's: ``iterations`` steps, and more (up to ``max_iterations``)
        while a step still moves the template more than ``converged_m`` — a fast motion."""
        _check(obs)
        f = self._strided(obs)
        with one_blas_thread():
            for k in range(max(self.cfg.iterations, self.cfg.max_iterations)):
                size = self._step(f)
                if k + 1 >= self.cfg.iterations and size < self.cfg.converged_m:
                    break

    def _strided(self, obs: Observation) -> _Strided:
        """Every ``stride``-th point of a frame, and the skinning of their canonical coordinates: once per frame,
        not once per step."""
        sub = slice(None, None, self.cfg.stride)

        def every(a: FloatArray) -> FloatArray:
            return np.asarray(a, np.float64)[sub]

        canonical = every(obs.canonical_m)
        strided = Observation(
            every(obs.points_m),
            None if obs.normals is None else every(obs.normals),
            canonical,
            every(obs.mass),
            None if obs.chroma is None else every(obs.chroma),
        )
        return _Strided(strided, *_skin(canonical, self._node_tree, self.skin_nodes.shape[1]))

    def _step(self, f: _Strided, *, surface: bool = True) -> float:
        """One Gauss-Newton step over every node's rotation (about its centre) and translation; returns the
        step's size: the largest distance a node's centre moved (m). ``surface=False``: the correspondences and
        the stiffness only (no surface or colour term)."""
        cfg, K = self.cfg, self.K
        P, normals, canonical_m, mass, chroma = (
            f.obs.points_m,
            f.obs.normals,
            f.obs.canonical_m,
            f.obs.mass,
            f.obs.chroma,
        )
        c = self.centres()
        blocks: list[_Block | _PointBlock] = []
        V, Nd = self.deformed()
        nearest = None  # each observed point's nearest template point (the surface term's query)
        if surface and cfg.w_plane > 0:
            dist, nearest = KDTree(V).query(P, k=1)
            self.last_residual_m = float(np.median(dist))  # before this step: the fit's residual, for free
            keep = dist < cfg.trim_m
            if normals is not None:
                keep &= (normals * Nd[nearest]).sum(axis=1) > cfg.min_normal_cos
            m, p = nearest[keep], P[keep]
            if len(m):
                nodes, w = self.skin_nodes[m], self.skin_w[m]
                _, arm = self._place(self.V[m], nodes, w, c)
                n = Nd[m][:, None, :]
                vals = np.concatenate([_cross(arm, n), np.broadcast_to(n, arm.shape)], axis=2) * w[..., None]
                r = ((V[m] - p) * Nd[m]).sum(axis=1)
                blocks.append(_Block(nodes, vals[:, None], r[:, None], cfg.w_plane))
        if cfg.w_correspondence > 0:
            blocks.append(self._point_block(canonical_m, f.nodes, f.weights, c, P, mass, cfg.w_correspondence))
        if nearest is not None and cfg.w_colour > 0 and chroma is not None and self.colour is not None:
            blocks += self._colour_blocks(P, chroma, V, nearest, c)
        blocks.append(self._rigidity_block(c))
        H, g = _normal_equations(blocks, K)
        H[np.diag_indices_from(H)] += cfg.damping
        # Positive definite (damped) unless the rows are not finite. LAPACK's own Cholesky and solve: SciPy's
        # cho_factor / cho_solve wrappers cost 0.07 ms more a step at 144 x 144.
        L, info = dpotrf(H, lower=1, clean=0)
        x, solved = dpotrs(L, g, lower=1) if info == 0 else (g, -1)
        x = -np.asarray(x).reshape(K, 6)
        if info != 0 or solved != 0 or not np.isfinite(x).all():
            raise InvalidInputError("the deformation fit's normal equations are singular or not finite")
        dR = Rotation.from_rotvec(x[:, :3]).as_matrix()
        self.R = dR @ self.R
        self.t = np.einsum("kij,kj->ki", dR, self.t - c) + c + x[:, 3:]
        return float(np.linalg.norm(x[:, 3:], axis=1).max())

    def _colour_blocks(
        self, P: FloatArray, chroma: FloatArray, V: FloatArray, nearest: np.ndarray, centres: FloatArray
    ) -> list[_Block | _PointBlock]:
        """The colour term: an observed point whose colour differs from its nearest template point's (a band edge
        the fit has not lined up) is pulled to the nearest template point of its own colour. Points whose
        colour already agrees add nothing: inside a band, colour says nothing, and their nearest-point rows would
        only hold the fit where it is (measured: tangential creep of ~1 mm an iteration)."""
        cfg = self.cfg
        known = np.isfinite(self.colour[:, 0])  # type: ignore[index]
        col = self.colour[nearest]  # type: ignore[index]
        off = known[nearest] & (np.linalg.norm(col - chroma, axis=1) > cfg.colour_mismatch)
        idx = np.nonzero(known)[0]
        if not off.any() or not len(idx):
            return []
        tree = KDTree(np.hstack([V[idx], cfg.colour_scale_m * self.colour[idx]]))  # type: ignore[index]
        _, j = tree.query(np.hstack([P[off], cfg.colour_scale_m * chroma[off]]), k=1)
        m = idx[j]
        keep = np.linalg.norm(V[m] - P[off], axis=1) < cfg.colour_trim_m
        m = m[keep]
        if not len(m):
            return []
        target = P[off][keep]
        nodes, w = self.skin_nodes[m], self.skin_w[m]
        return [self._point_block(self.V[m], nodes, w, centres, target, np.ones(len(m)), cfg.w_colour)]

    def _point_block(
        self,
        x: FloatArray,
        nodes: np.ndarray,
        w: FloatArray,
        centres: FloatArray,
        target: FloatArray,
        weight: FloatArray,
        term: float,
    ) -> _PointBlock:
        """Three rows per point: its blended position minus ``target``, weighted by ``weight`` (n,)."""
        y, arm = self._place(x, nodes, w, centres)
        sw = np.sqrt(np.maximum(weight, 0.0))
        return _PointBlock(nodes, w * sw[:, None], arm, (y - target) * sw[:, None], term)

    def _rigidity_block(self, c: FloatArray) -> _PointBlock:
        """Three rows per edge (j, k): where node j's motion puts node k's centre, minus where k's puts it (a point
        moved by node j alone, less node k's centre: weights +1 and −1, no lever arm at k)."""
        j, k = self.edges.T
        arm = np.einsum("nij,nj->ni", self.R[j], self.g[k] - self.g[j])
        arms = np.stack([arm, np.zeros_like(arm)], axis=1)
        u = np.broadcast_to(np.array([1.0, -1.0]), (len(j), 2))
        return _PointBlock(self.edges, u, arms, arm + c[j] - c[k], self.cfg.w_rigidity)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b over the last axis, broadcast (np.cross's axis handling costs more than the product here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@dataclass(frozen=True)
class _Block:
    """Residual rows in groups that share their nodes (an observed point's plane row, an edge's three rows):
    group i's rows ``vals[i, a]`` have the 6-vector ``vals[i, a, q]`` at node ``nodes[i, q]``'s columns and
    residual ``r[i, a]``."""

    nodes: np.ndarray  # (G, q) distinct within a group
    vals: FloatArray  # (G, a, q, 6)
    r: FloatArray  # (G, a)
    weight: float


@dataclass(frozen=True)
class _PointBlock:
    """Point-to-point rows: point i's blended position minus its target, ``r[i]`` (3,), moves by
    Σ_q u[i, q] (ω_q × arm[i, q] + δ_q) under the step (ω_q, δ_q) of its nodes ``nodes[i]``."""

    nodes: np.ndarray  # (n, q)
    u: FloatArray  # (n, q) blend weight times the point's square-root weight
    arm: FloatArray  # (n, q, 3) R_q (x − g_q), world
    r: FloatArray  # (n, 3) residual times the point's square-root weight
    weight: float


def _normal_equations(blocks: list[_Block | _PointBlock], K: int) -> tuple[FloatArray, FloatArray]:
    """JᵀJ (6K, 6K) and Jᵀr (6K,) of the weighted rows, only their non-zero node-pair blocks added (compiled:
    :mod:`.deform_kernels`, where the cost is measured)."""
    n = 6 * K
    H, g = np.zeros((n, n)), np.zeros(n)
    for b in blocks:
        if isinstance(b, _PointBlock):
            add_point_rows(H, g, _index(b.nodes), _real(b.u), _real(b.arm), _real(b.r), float(b.weight))
        else:
            add_dense_rows(H, g, _index(b.nodes), _real(b.vals), _real(b.r), float(b.weight))
    return H, g


def _index(a: np.ndarray) -> np.ndarray:
    """Node indices as the compiled kernels take them (one signature: int64); their bounds are checked where they
    are made (:func:`_skin`)."""
    return np.ascontiguousarray(a, np.int64)


def _real(a: FloatArray) -> FloatArray:
    return np.ascontiguousarray(a, np.float64)


def _check(obs: Observation) -> None:
    P = np.asarray(obs.points_m)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0 or not np.isfinite(P).all():
        raise InvalidInputError(f"the deformation fit needs a finite (N, 3) cloud, got shape {P.shape}")
    for name, a, width in (
        ("normals", obs.normals, 3),
        ("canonical coordinates", obs.canonical_m, 3),
        ("assignment masses", obs.mass, None),
        ("chromaticities", obs.chroma, 2),
    ):
        if a is None:
            continue
        a = np.asarray(a)
        if a.shape != ((len(P),) if width is None else (len(P), width)) or not np.isfinite(a).all():
            raise InvalidInputError(f"the deformation fit needs finite {name}, one per point; got shape {a.shape}")
