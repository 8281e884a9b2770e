"""Reference read-outs for ``corr-eval``: the paper's affinity argmax and the canonical nearest point.

No task uses them at run time (``readout.py`` has the read-outs that do); ``corr-eval --transfer
affinity|canonical`` scores them on the same frames as the run-time read-out, and ``network[observed-only]``
is the canonical one without unseen contacts.

``affinity``   the paper's rule: source point ``i`` and target point ``j`` have affinity
               ``C(i, j) = ⟨A_s(i,:), A_t(j,:)⟩``; each contact moves to the best-scoring target point;
``canonical``  each contact's canonical coordinate ``Â_s(i,:) P_ref`` matched to the target point whose own
               canonical coordinate is nearest; a contact with no observed point within
               ``hidden_contact_m`` is read from the adapted template ``P̂_ref`` instead.
"""

from __future__ import annotations

import numpy as np

from dualmanip.geometric.correspondence import Correspondence, canonical_coords
from dualmanip.geometric.readout import Reading
from dualmanip.geometric.template import Template
from dualmanip.geometry import transform_points
from dualmanip.types import FloatArray


def contact_rows(A_s: FloatArray, P_s: FloatArray, contacts_world_m: FloatArray, radius_m: float = 0.006) -> FloatArray:
    """(2, M) source assignment rows for the contacts: the mean row of source points within
    ``radius_m`` of each contact (its nearest point when none) — a little smoothing against noise."""
    rows = []
    for c in contacts_world_m:
        d = np.linalg.norm(P_s - c, axis=1)
        near = d < radius_m
        if not near.any():
            near = d == d.min()
        rows.append(A_s[near].mean(axis=0))
    return np.stack(rows)


def transfer_contacts(rows_s: FloatArray, A_t: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """Indices (2,) of the best target points and their cosine affinities (2,) in [0, 1].

    ``C = rows_s A_tᵀ`` is only ever needed for the two contact rows, so this is (2, M) x (M, N)."""
    C = rows_s @ A_t.T
    j = np.argmax(C, axis=1)
    norm_s = np.linalg.norm(rows_s, axis=1)
    norm_t = np.linalg.norm(A_t[j], axis=1)
    cos = C[np.arange(len(j)), j] / np.maximum(norm_s * norm_t, 1e-12)
    return j, np.clip(cos, 0.0, 1.0)


def contact_canonical(rows_s: FloatArray, P_ref: FloatArray) -> FloatArray:
    """(2, 3) canonical (template-frame) coordinates of the source contacts, ``Â_s(i,:) P_ref`` with
    row-normalised rows. Constant for a grasp: computed once, in ``set_grasp``."""
    return (rows_s / np.maximum(rows_s.sum(axis=1, keepdims=True), 1e-12)) @ P_ref


def transfer_contacts_canonical(z_c: FloatArray, Z_t: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """Alternative read-out of the same shared-template correspondence: each contact's canonical
    coordinate ``z_c`` (:func:`contact_canonical`) is matched to the target point whose canonical
    coordinate ``Z_t = Â_t P_ref`` (N, 3) is nearest. The argmax of ``C = A_s A_tᵀ`` picks any point inside
    a blurry assignment's support; the canonical read-out uses the assignment's mean, which is sharper.
    Returns the indices (2,) and the canonical distances (2,) in the template's units (metres)."""
    d = np.linalg.norm(Z_t[None, :, :] - z_c[:, None, :], axis=2)
    j = np.argmin(d, axis=1)
    return j, d[np.arange(len(j)), j]


class AffinityReadOut:
    name = "affinity"

    def __init__(self, template: Template) -> None:
        self.template = template

    def reset(self) -> None:
        pass

    def anchor(self, corr: Correspondence, T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> None:
        self.rows_s = contact_rows(corr.A, corr.points_m, contacts_world_m)

    def read(self, corr: Correspondence, *, fresh: bool, timing: dict[str, float]) -> Reading:
        j, cos = transfer_contacts(self.rows_s, corr.A)
        mass = float(np.clip(corr.row_mass[j].min(), 0, 1))
        return Reading(corr.points_m[j], cos * mass, from_template=np.zeros(len(j), bool))


class CanonicalReadOut:
    name = "canonical"

    def __init__(self, template: Template, *, hidden_contact_m: float | None = 0.015, halving_m: float = 0.01) -> None:
        self.template, self.hidden_contact_m, self.halving_m = template, hidden_contact_m, halving_m
        self.needs_adapted_template = hidden_contact_m is not None

    def reset(self) -> None:
        pass

    def anchor(self, corr: Correspondence, T_world_grasp: FloatArray, contacts_world_m: FloatArray) -> None:
        rows_s = contact_rows(corr.A, corr.points_m, contacts_world_m)
        self.z_s = contact_canonical(rows_s, self.template.points_m)
        # The template points the contacts correspond to (read from P̂_ref when a contact is unseen).
        self.m_s = transfer_contacts_canonical(self.z_s, self.template.points_m)[0]

    def read(self, corr: Correspondence, *, fresh: bool, timing: dict[str, float]) -> Reading:
        j, d = transfer_contacts_canonical(self.z_s, canonical_coords(corr, self.template.points_m))
        cos = 0.5 ** (d / self.halving_m)
        contacts = corr.points_m[j]
        observed = np.ones(len(j), bool)
        if self.hidden_contact_m is not None and corr.deformed_norm is not None:
            observed = d <= self.hidden_contact_m
            # An unseen contact: where the adapted template puts it, trusted as far as the fit is.
            contacts[~observed] = transform_points(corr.T_world_norm, corr.deformed_norm[self.m_s[~observed]])
            cos = np.where(observed, cos, 0.5 ** (corr.residual_m / self.halving_m))
        mass = float(np.clip(corr.row_mass[j[observed]].min(), 0, 1)) if observed.any() else 1.0
        return Reading(contacts, cos * mass, from_template=~observed)


REFERENCES = ("affinity", "canonical")


def reference_read_out(name: str, template: Template) -> AffinityReadOut | CanonicalReadOut:
    return AffinityReadOut(template) if name == "affinity" else CanonicalReadOut(template)
