"""The masks recorded with a simulated bag, replayed: the oracle segmenter's output, frame by frame.

This is simulator ground truth stored in the bag (``<ns>/dualmanip/masks``), named for what it is. It
lets a replay see exactly the masks the live run saw; a bag of a real cell has none (use ``--segmenter
sam3`` there).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import InvalidInputError
from dualmanip.scene import Catalogue
from dualmanip.semantic.segmentation import Mask, resolve_prompt
from dualmanip.types import CameraFrame


def mask_label(catalogue: Catalogue, prompt: str) -> str:
    """The canonical name a prompt's mask is stored under (``"block fish: body"``)."""
    entry, region = resolve_prompt(catalogue, prompt)
    return f"{entry.name}: {region.name}" if region else entry.name


def all_labels(catalogue: Catalogue) -> list[str]:
    """Every object of the catalogue, and every region of each."""
    return [lab for e in catalogue.objects for lab in (e.name, *(f"{e.name}: {r.name}" for r in e.regions))]


class RecordedMasks:
    """A :class:`~dualmanip.semantic.segmentation.Segmenter` over the masks recorded with a bag."""

    def __init__(self, masks: dict[tuple[str, int], dict[str, NDArray[np.bool_]]], catalogue: Catalogue) -> None:
        if not masks:
            raise InvalidInputError(
                "this bag has no recorded masks (a real cell's bag has none): replay it with --segmenter sam3"
            )
        self.masks, self.catalogue = masks, catalogue

    @property
    def name(self) -> str:
        return "recorded-oracle"

    def segment(self, frame: CameraFrame, prompt: str) -> Mask:
        label = mask_label(self.catalogue, prompt)
        by_prompt = self.masks.get((frame.camera, int(round(frame.time_s * 1e9))))
        if by_prompt is None or label not in by_prompt:
            raise InvalidInputError(
                f"no recorded mask of {label!r} on the {frame.camera!r} frame at {frame.time_s:.3f} s"
            )
        m = by_prompt[label]
        return Mask(frame.camera, m, 1.0 if m.any() else 0.0, label)
