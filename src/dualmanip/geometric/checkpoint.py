"""Correspondence-network checkpoints: one file per object with everything needed to use or resume it.

A checkpoint holds the network config, weights, the template it was trained against, the loss weights,
the training config, the step, metrics and the optimiser state (for resuming). :func:`load_checkpoint`
refuses a corrupt, truncated or mismatched file with a :class:`CheckpointError` that says what is wrong.
A category's network (trained on several instances, ``extra["category"]``) loads for any user object,
against that object's own template, made from its mesh.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dualmanip.errors import DualManipError
from dualmanip.geometric.network import CorrespondenceNet, NetConfig
from dualmanip.geometric.template import Template

FORMAT = "dualmanip-correspondence-v1"
_REQUIRED = ("format", "object", "net_config", "state_dict", "template", "step", "train_config", "loss_weights")
CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "assets" / "checkpoints"


class CheckpointError(DualManipError):
    """A checkpoint file is missing, corrupt or does not match what is asked of it."""


@dataclass
class Checkpoint:
    object: str
    net: CorrespondenceNet
    template: Template
    step: int
    train_config: dict[str, Any]
    loss_weights: dict[str, float]
    metrics: dict[str, float]
    optimizer_state: dict[str, Any] | None = None
    extra: dict[str, Any] | None = None


def shipped_path(obj: str) -> Path:
    return CHECKPOINT_DIR / f"{obj.replace(' ', '_')}.pt"


def default_path(obj: str) -> Path:
    """Where ``obj``'s network is read from: a user object's in the user directory, a built-in's shipped."""
    from dualmanip.objects.store import checkpoint_path, is_user_object

    return checkpoint_path(obj) if is_user_object(obj) else shipped_path(obj)


def git_revision() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _plain(x: Any) -> Any:
    """JSON-plain copy (numpy scalars → Python numbers) so ``torch.load(weights_only=True)`` accepts it."""
    return json.loads(json.dumps(x, default=lambda v: v.item() if hasattr(v, "item") else str(v)))


def save_checkpoint(ck: Checkpoint, path: Path, *, with_optimizer: bool = True) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "object": ck.object,
        "net_config": ck.net.cfg.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in ck.net.state_dict().items()},
        "template": {k: torch.as_tensor(np.asarray(v)) for k, v in ck.template.to_arrays().items()},
        "step": ck.step,
        "train_config": _plain(ck.train_config),
        "loss_weights": _plain(ck.loss_weights),
        "metrics": _plain(ck.metrics),
        "optimizer": _optimizer_plain(ck.optimizer_state) if with_optimizer else None,
        "extra": _plain(ck.extra or {}),
        "git_revision": git_revision(),
    }
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # atomic: an interrupted save never leaves a half-written checkpoint
    return path


def _optimizer_plain(state: dict[str, Any] | None) -> dict[str, Any] | None:
    if state is None:
        return None
    return {k: (_plain(v) if k == "rng" else v) for k, v in state.items()}


def load_checkpoint(path: Path, *, expect_object: str | None = None) -> Checkpoint:
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}; train one with `dualmanip train --object …`")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle/zip errors have many types
        raise CheckpointError(
            f"checkpoint {path} is corrupt or not a DualManip checkpoint ({type(exc).__name__})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint")
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    extra = payload.get("extra") or {}
    instance = expect_object is not None and payload["object"] != expect_object
    if instance and "category" not in extra:
        raise CheckpointError(f"checkpoint {path} is for {payload['object']!r}, not {expect_object!r}")
    try:
        cfg = NetConfig(**payload["net_config"])
        net = CorrespondenceNet(cfg)
        net.load_state_dict(payload["state_dict"])
    except (TypeError, RuntimeError) as exc:
        raise CheckpointError(f"checkpoint {path} does not match this version's network: {exc}") from exc
    t = {k: v.numpy() for k, v in payload["template"].items()}
    template = Template.from_arrays(payload["object"], t)
    if instance:  # a category's network on one of its instances: the instance's own template
        assert expect_object is not None
        template = instance_template(expect_object, path)
    if template.points_m.shape != (len(template.points_m), 3) or not np.all(np.isfinite(template.points_m)):
        raise CheckpointError(f"checkpoint {path} has a malformed template")
    net.eval()
    return Checkpoint(
        str(expect_object) if instance else payload["object"],
        net,
        template,
        int(payload["step"]),
        payload["train_config"],
        payload["loss_weights"],
        payload.get("metrics", {}),
        payload.get("optimizer"),
        extra,
    )


def instance_template(obj: str, path: Path) -> Template:
    """The template of a user object from its own mesh (its scan), for a category network (``path``)."""
    from dualmanip.geometric.template import template_from_mesh
    from dualmanip.objects.store import user_object

    spec = user_object(obj)
    if spec is not None:
        return template_from_mesh(spec.folder / "visual.obj", name=obj)
    raise CheckpointError(
        f"{path} is a category network: {obj!r} needs its own mesh for a template (dualmanip object add)"
    )
