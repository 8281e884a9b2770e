"""The models behind the shared interfaces, chosen by name: the embedded defaults or the real ones.

============  ==========================================  ==========================================
interface     embedded (default, no model, no download)   real (configured by the user)
============  ==========================================  ==========================================
planner       ``embedded``: rule-based stages, and the      ``vlm``: an OpenAI-compatible endpoint
              rule-based constraint generator                (``--vlm-url``, ``--vlm-model``,
                                                             ``--vlm-api-key-env``) plans the stages
                                                             from the first frames' images and picks
                                                             the placement's relations
segmenter     ``oracle``: the simulator's masks (a          ``sam3``: SAM 3 weights in
              stand-in, simulation only)                     ``$DUALMANIP_SAM3_PATH`` (or ``--sam3-path``)
grasps        ``antipodal``: the embedded sampler            ``anygrasp``: the AnyGrasp SDK in
                                                             ``$DUALMANIP_ANYGRASP_DIR``
============  ==========================================  ==========================================

A real model's call is charged its measured wall time in simulated time (work kinds under
:data:`~dualmanip.runtime.latency.MODEL_CALL`). :meth:`Backends.preflight` builds each real backend once
before an episode, so a missing endpoint, key or weights is a one-line
:class:`~dualmanip.errors.ConfigError` that says how to configure it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from dualmanip.errors import ConfigError
from dualmanip.types import FloatArray

if TYPE_CHECKING:
    from dualmanip.interaction.grasp_sampler import GraspSampler
    from dualmanip.semantic.constraint_generation import ConstraintGenerator
    from dualmanip.semantic.planner import Planner
    from dualmanip.semantic.segmentation import Segmenter
    from dualmanip.semantic.vlm import VLMConfig

PlannerName = Literal["embedded", "vlm"]
SegmenterName = Literal["oracle", "sam3"]
GraspsName = Literal["antipodal", "anygrasp"]


@dataclass(frozen=True)
class Backends:
    """Which model sits behind each interface (see the module doc), shared by every method of a run."""

    planner: PlannerName = "embedded"
    segmenter: SegmenterName = "oracle"
    grasps: GraspsName = "antipodal"
    vlm_url: str = "http://127.0.0.1:8000/v1"  # vLLM's default; Ollama: http://127.0.0.1:11434/v1
    vlm_model: str = ""
    vlm_api_key_env: str = "OPENAI_API_KEY"
    vlm_timeout_s: float = 30.0
    vlm_max_retries: int = 1
    sam3_path: str | None = None  # None: $DUALMANIP_SAM3_PATH
    anygrasp_dir: str | None = None  # None: $DUALMANIP_ANYGRASP_DIR

    @property
    def real_planner(self) -> bool:
        return self.planner != "embedded"

    def vlm_config(self) -> VLMConfig:
        from dualmanip.semantic.vlm import VLMConfig

        if not self.vlm_model.strip():
            raise ConfigError(
                "--planner vlm needs --vlm-model (the name your server serves) and --vlm-url (an OpenAI-compatible "
                "endpoint, e.g. http://127.0.0.1:8000/v1 for vLLM); the key, if any, is read from --vlm-api-key-env"
            )
        return VLMConfig(
            self.vlm_url,
            self.vlm_model,
            api_key_env=self.vlm_api_key_env,
            timeout_s=self.vlm_timeout_s,
            max_retries=self.vlm_max_retries,
        )

    def make_planner(self) -> Planner:
        from dualmanip.semantic.planner import get_planner

        if self.planner == "vlm":
            return get_planner("vlm", config=self.vlm_config())
        return get_planner(self.planner)

    def make_constraints(self) -> ConstraintGenerator:
        from dualmanip.semantic.constraint_generation import get_constraint_generator

        if self.planner == "vlm":
            from dualmanip.semantic.vlm import VLMClient

            return get_constraint_generator("vlm", client=VLMClient(self.vlm_config()))
        return get_constraint_generator("embedded")

    def make_sampler(self, T_world_cam: FloatArray | None = None) -> GraspSampler:
        """The grasp detector; ``T_world_cam``: the camera whose frame AnyGrasp's workspace is defined in."""
        from dualmanip.interaction.grasp_sampler import get_grasp_sampler

        if self.grasps == "anygrasp":  # the network is loaded once per process
            return get_grasp_sampler("anygrasp", detector=_anygrasp(self.anygrasp_dir), T_world_cam=T_world_cam)
        return get_grasp_sampler(self.grasps)

    def make_segmenter(self, oracle: Any = None) -> Segmenter:
        """SAM 3, or ``oracle`` (the simulated cell's own, which only it can build)."""
        if self.segmenter == "oracle":
            if oracle is None:
                raise ConfigError(
                    "the 'oracle' segmenter exists only in simulation; use --segmenter sam3 on a real cell"
                )
            return oracle
        return _segmenter(self.segmenter, self.sam3_path)

    def preflight(self) -> None:
        """Build every real backend once (and reach the VLM endpoint): a one-line ConfigError if one is missing."""
        if self.planner == "vlm":
            from dualmanip.semantic.vlm import VLMClient

            VLMClient(self.vlm_config()).ping()
        if self.segmenter != "oracle":
            self.make_segmenter()
        if self.grasps != "antipodal":
            _anygrasp(self.anygrasp_dir)

    def describe(self) -> dict[str, object]:
        """What a stored row records: the names, and the endpoint and model of a real planner."""
        d: dict[str, object] = {"planner": self.planner, "segmenter": self.segmenter, "grasps": self.grasps}
        if self.real_planner:
            d |= {"vlm_url": self.vlm_url, "vlm_model": self.vlm_model}
        return d


@functools.lru_cache(maxsize=2)
def _segmenter(name: str, path: str | None) -> Segmenter:
    """A real segmenter, its weights loaded once per process."""
    from dualmanip.semantic.segmentation import get_segmenter

    return get_segmenter(name, path=path)


@functools.lru_cache(maxsize=2)
def _anygrasp(sdk_dir: str | None) -> Any:
    """The AnyGrasp network, loaded once per process."""
    from dualmanip.interaction.grasp_sampler import AnyGraspSampler

    return AnyGraspSampler(sdk_dir=sdk_dir).detector
