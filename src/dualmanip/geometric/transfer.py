"""Grasp contacts and grasp reconstruction (paper, "Grasp Transfer and Reconstruction").

A grasp is two intended contacts ``c_1, c_2`` on the object, found where its pads touch the cloud. The
grasp is rebuilt from the transferred contacts (the read-outs', :mod:`~dualmanip.geometric.readout`): centre
= their midpoint plus the source grasp's offset from its own contact midpoint (the paper's height
correction), closing axis = the source's carried by the smallest turn onto the contact direction,
approach = the source approach made orthogonal to it. The paper's own read-out, the argmax of the affinity
``C = A_s A_tᵀ``, is kept as a reference in :mod:`~dualmanip.geometric.evaluation.references`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dualmanip.errors import InvalidInputError
from dualmanip.robot.spec import ROBOTIQ_2F140
from dualmanip.types import FloatArray


@dataclass(frozen=True)
class SourceGrasp:
    """What is kept of the initial grasp ``T_s^g`` for transfer (computed once per grasp)."""

    T_world_grasp: FloatArray  # (4, 4)
    contacts_world_m: FloatArray  # (2, 3)
    offset_grasp_m: FloatArray  # (3,) TCP minus contact midpoint, in the grasp frame


def contact_indices_from_grasp(
    T_world_grasp: FloatArray, cloud_world_m: FloatArray, *, pad_half_m: tuple[float, float] | None = None
) -> tuple[int, int]:
    """Indices into ``cloud_world_m`` of the two points a parallel-jaw grasp touches: the outermost points
    along the closing axis inside the pads' footprint (x within the pad width, z within the pad length),
    -y side first. Raises :class:`InvalidInputError` when the footprint holds no points on either side."""
    hx, hz = pad_half_m or (ROBOTIQ_2F140.pad_width_m / 2, ROBOTIQ_2F140.pad_length_m / 2)
    R, p = T_world_grasp[:3, :3], T_world_grasp[:3, 3]
    local = (np.asarray(cloud_world_m) - p) @ R
    inside = (
        (np.abs(local[:, 0]) <= hx) & (np.abs(local[:, 2]) <= hz) & (np.abs(local[:, 1]) <= ROBOTIQ_2F140.stroke_m / 2)
    )
    if inside.sum() < 2 or not (local[inside, 1] < 0).any() or not (local[inside, 1] > 0).any():
        raise InvalidInputError("the grasp's pad footprint holds no object points on both sides")
    sel = np.flatnonzero(inside)
    return int(sel[np.argmin(local[sel, 1])]), int(sel[np.argmax(local[sel, 1])])


def contacts_from_grasp(
    T_world_grasp: FloatArray, cloud_world_m: FloatArray, *, pad_half_m: tuple[float, float] | None = None
) -> FloatArray:
    """The two surface points (2, 3) a parallel-jaw grasp touches (see :func:`contact_indices_from_grasp`)."""
    lo, hi = contact_indices_from_grasp(T_world_grasp, cloud_world_m, pad_half_m=pad_half_m)
    return np.stack([cloud_world_m[lo], cloud_world_m[hi]])


def make_source_grasp(T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> SourceGrasp:
    mid = contacts_world_m.mean(axis=0)
    offset = T_world_grasp[:3, :3].T @ (T_world_grasp[:3, 3] - mid)
    return SourceGrasp(T_world_grasp.copy(), np.asarray(contacts_world_m, float).copy(), offset)


def _smallest_turn(u: FloatArray, v: FloatArray) -> FloatArray:
    """The rotation (3, 3) by the smallest angle taking the direction of ``u`` (3,) onto that of ``v`` (3,) or of
    ``-v``, whichever is nearer (a pinch is the same with its jaws swapped; the caller keeps the jaws' sides)."""
    a = u / np.linalg.norm(u)
    b = v / np.linalg.norm(v)
    if a @ b < 0:
        b = -b
    # Rodrigues' formula for the turn about a x b, written out: scipy's Rotation.align_vectors gives the same to
    # 3e-16 but takes 150 us against 20 us, and this runs every frame
    k = np.cross(a, b)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + K + (K @ K) / (1.0 + float(a @ b))


def reconstruct_grasp(
    source: SourceGrasp,
    contacts_t_world_m: FloatArray,
    *,
    R_world_rel: FloatArray | None = None,
    min_separation_m: float = 0.0,
) -> FloatArray:
    """``T_t^g`` from the transferred contacts (2, 3), aligned with the source grasp's other axes.

    Across a thin part (a RAM module's 1.3 mm board, seen as ~1 cm by a stereo camera) the two contacts are
    closer together than their transfer error, so the line between them says nothing about the closing
    direction: when they are less than ``min_separation_m`` apart and the object's rotation since the
    source frame ``R_world_rel`` (3, 3; the network's rigid estimate) is given, the closing axis is the
    source's rotated by it instead. The centre is the contacts' midpoint either way.

    Otherwise the closing axis is the source's, carried by the smallest turn that takes the source contacts'
    line onto the transferred one (the paper's ``(c2 - c1) / |c2 - c1|`` when the source contacts lie along the
    source closing axis). Contacts read off a cloud seen from above rarely do: across a tube the far pad's
    outermost seen point sits higher than the near pad's, and the line between a level pinch's contacts tilts by
    15-20 degrees on the snake. Taking that line itself as the closing axis rebuilt a grasp tilted by as much on
    a frame where nothing had moved."""
    c1, c2 = contacts_t_world_m
    d = c2 - c1
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or (n < 1e-6 and R_world_rel is None):
        raise InvalidInputError("transferred contacts coincide: cannot rebuild a closing axis")
    d_s = source.contacts_world_m[1] - source.contacts_world_m[0]
    src_sep = float(np.linalg.norm(d_s))
    R_s = source.T_world_grasp[:3, :3]
    if R_world_rel is not None and (min(n, src_sep) < min_separation_m or n < 1e-6):
        y = R_world_rel @ R_s[:, 1]
        y /= np.linalg.norm(y)
    elif src_sep > 1e-9:
        y = _smallest_turn(d_s, d) @ R_s[:, 1]
    else:
        y = d / n
    if y @ R_s[:, 1] < 0:  # the same jaw stays on the same side
        y = -y
    z = R_s[:, 2] - (R_s[:, 2] @ y) * y
    if np.linalg.norm(z) < 1e-6:  # closing axis turned onto the approach: keep the source x instead
        z = np.cross(R_s[:, 0], y)
    z /= np.linalg.norm(z)
    R_t = np.stack([np.cross(y, z), y, z], axis=1)
    T = np.eye(4)
    T[:3, :3] = R_t
    T[:3, 3] = (c1 + c2) / 2 + R_t @ source.offset_grasp_m
    return T
