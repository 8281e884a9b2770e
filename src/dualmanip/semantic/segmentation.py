"""The segmentation step behind one interface: ``Segmenter.segment(frame, prompt) -> Mask``.

A prompt names an object (``"bucket"``, an alias, any case) or a region of one, written
``"OBJECT: REGION"`` where REGION is the region's catalogue name or its description
(``"pc chassis: RAM slot"``, ``"bowl: the open top of the bowl"``); :func:`prompt_for` writes it from a
plan's :class:`~dualmanip.semantic.plan.ObjectRef`. An open-vocabulary segmenter reads REGION as a noun
phrase and looks for it inside the object's mask (the paper prompts SAM 3 on object-centric crops).

Two segmenters, chosen by name with :func:`get_segmenter`:

* ``oracle`` — :class:`~dualmanip.sim.oracle_segmenter.OracleSegmenter`, the simulator's stand-in for
  SAM 3 (the same for every method). It reads simulator state, so it lives under ``sim/``.
* ``sam3`` — :class:`Sam3Segmenter`, SAM 3 through Hugging Face ``transformers`` when it and the weights
  are installed (``DUALMANIP_SAM3_PATH`` or the constructor's ``path``); otherwise a :class:`ConfigError`
  that says what to install.

:func:`object_cloud` turns masks of every camera into one fused world-frame point cloud.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from dualmanip.errors import ConfigError, InvalidInputError, UnknownNameError
from dualmanip.pointcloud import backproject, fuse
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.plan import ObjectRef
from dualmanip.types import CameraFrame, PointCloud

SAM3_ENV = "DUALMANIP_SAM3_PATH"


@dataclass(frozen=True)
class Mask:
    """A binary mask of one prompt in one camera's image: ``mask`` (H, W) bool, ``score`` in [0, 1]."""

    camera: str
    mask: NDArray[np.bool_]
    score: float
    label: str

    @property
    def n_pixels(self) -> int:
        return int(self.mask.sum())


@runtime_checkable
class Segmenter(Protocol):
    """Masks an object or a region of one in a camera frame (see the module doc for the prompt format).

    An empty mask (nothing found) is a valid answer with ``score`` 0; a prompt the segmenter cannot
    interpret at all raises :class:`~dualmanip.errors.UnknownNameError`.
    """

    @property
    def name(self) -> str: ...

    def segment(self, frame: CameraFrame, prompt: str) -> Mask: ...


def prompt_for(ref: ObjectRef, *, region: bool = True) -> str:
    """The prompt for a plan's object reference: ``"name: region"``, or the bare name (whole object)."""
    return f"{ref.name}: {ref.region}" if region and ref.region else ref.name


def _key(text: str) -> str:
    return " ".join(text.lower().replace("'", "").split())


def resolve_prompt(catalogue: Catalogue, prompt: str) -> tuple[ObjectEntry, Region | None]:
    """The catalogue object (and region) a prompt names; :class:`UnknownNameError` when none matches."""
    obj_text, _, region_text = prompt.partition(":")
    key = _key(obj_text)
    entry = next((o for o in catalogue.objects if key in (_key(o.name), *map(_key, o.aliases))), None)
    if entry is None:
        known = [o.name for o in catalogue.objects] + [a for o in catalogue.objects for a in o.aliases]
        raise UnknownNameError("object", obj_text.strip(), known)
    if not region_text.strip():
        return entry, None
    rkey = _key(region_text)
    for r in entry.regions:
        if rkey in (_key(r.name), _key(r.description)):
            return entry, r
    raise UnknownNameError(f"region of {entry.name}", region_text.strip(), [r.name for r in entry.regions])


class Sam3Segmenter:
    """SAM 3 (Promptable Concept Segmentation) through Hugging Face ``transformers``.

    ``path``: a local directory with the SAM 3 weights and processor files (from ``facebook/sam3``), or
    the environment variable ``DUALMANIP_SAM3_PATH``; loading never downloads (``local_files_only``).
    Region prompts ``"OBJECT: REGION"`` segment OBJECT first and then REGION inside its bounding box (an
    object-centric crop, as in the paper); the best-scoring instance above ``threshold`` is returned.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        device: str | None = None,
        threshold: float = 0.4,
        mask_threshold: float = 0.5,
    ) -> None:
        where = path if path is not None else os.environ.get(SAM3_ENV)
        if not where:
            raise ConfigError(
                f"SAM 3 is not configured: set {SAM3_ENV} (or pass path=) to a local copy of the facebook/sam3 "
                "weights, and install transformers>=5 with torch; or use the 'oracle' segmenter in simulation"
            )
        if not os.path.isdir(where):
            raise ConfigError(f"SAM 3 weights directory {str(where)!r} does not exist; fix {SAM3_ENV} or path=")
        try:
            import torch
            from transformers import Sam3Model, Sam3Processor
        except ImportError as e:
            raise ConfigError(
                f"SAM 3 needs Hugging Face transformers with Sam3Model (transformers>=5; `pip install "
                f"'transformers>=5'`), which could not be imported ({e}); or use the 'oracle' segmenter"
            ) from None
        self._torch = torch
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.threshold, self.mask_threshold = threshold, mask_threshold
        try:
            self.processor = Sam3Processor.from_pretrained(where, local_files_only=True)
            self.model = Sam3Model.from_pretrained(where, local_files_only=True).to(self.device).eval()
        except (OSError, ValueError) as e:
            raise ConfigError(f"could not load SAM 3 from {str(where)!r}: {e}") from None

    @property
    def name(self) -> str:
        return "sam3"

    def _best(self, image: NDArray[np.uint8], text: str) -> tuple[NDArray[np.bool_], float]:
        from PIL import Image

        inputs = self.processor(images=Image.fromarray(image), text=text, return_tensors="pt").to(self.device)
        with self._torch.no_grad():
            outputs = self.model(**inputs)
        result = self.processor.post_process_instance_segmentation(
            outputs,
            threshold=self.threshold,
            mask_threshold=self.mask_threshold,
            target_sizes=inputs.get("original_sizes").tolist(),
        )[0]
        scores = np.asarray(result["scores"].float().cpu()) if len(result["scores"]) else np.zeros(0)
        if scores.size == 0:
            return np.zeros(image.shape[:2], bool), 0.0
        k = int(np.argmax(scores))
        return np.asarray(result["masks"][k].cpu(), dtype=bool), float(scores[k])

    def segment(self, frame: CameraFrame, prompt: str) -> Mask:
        if frame.rgb is None:
            raise InvalidInputError(f"SAM 3 needs colour images; the {frame.camera!r} frame has none")
        obj, _, region = (s.strip() for s in prompt.partition(":"))
        mask, score = self._best(frame.rgb, obj)
        if region and mask.any():
            rows, cols = np.nonzero(mask)
            r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            sub, score = self._best(np.ascontiguousarray(frame.rgb[r0:r1, c0:c1]), region)
            mask = np.zeros_like(mask)
            mask[r0:r1, c0:c1] = sub
        return Mask(frame.camera, mask, score if mask.any() else 0.0, prompt)


def _oracle(*args: Any, **kwargs: Any) -> Segmenter:
    """The simulator's oracle (it reads the simulator: only a simulated cell can build it)."""
    import importlib

    cls = importlib.import_module("dualmanip.sim.oracle_segmenter").OracleSegmenter
    return cls(*args, **kwargs)


SEGMENTERS: dict[str, Callable[..., Segmenter]] = {"oracle": _oracle, "sam3": Sam3Segmenter}


def get_segmenter(name: str, *args: Any, **kwargs: Any) -> Segmenter:
    """The segmenter registered as ``name``: ``get_segmenter("oracle", model, data, catalogue)``,
    ``get_segmenter("sam3", path=...)``."""
    if name not in SEGMENTERS:
        raise UnknownNameError("segmenter", name, SEGMENTERS)
    return SEGMENTERS[name](*args, **kwargs)


def masked_cloud(
    frames: Mapping[str, CameraFrame] | Sequence[CameraFrame], segmenter: Segmenter, prompt: str, *, stride: int = 1
) -> tuple[PointCloud, int]:
    """World points of ``prompt``'s masks in every frame, fused; and how many cameras contributed points."""
    seq = list(frames.values()) if isinstance(frames, Mapping) else list(frames)
    clouds = [backproject(f, segmenter.segment(f, prompt).mask, stride=stride) for f in seq]
    return fuse(clouds), sum(len(c) > 0 for c in clouds)


def object_cloud(
    frames: Mapping[str, CameraFrame] | Sequence[CameraFrame], segmenter: Segmenter, name: str, *, stride: int = 1
) -> PointCloud:
    """The fused world-frame cloud of object (or ``"object: region"``) ``name`` over all cameras."""
    return masked_cloud(frames, segmenter, name, stride=stride)[0]
