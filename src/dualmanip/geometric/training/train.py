"""Training the correspondence network for one object: seeded, resumable, with a progress bar.

``dualmanip train --object NAME`` renders the object's dataset (cached under ``outputs/data``), then
optimises the paper's objective (:mod:`.losses`) on random observation pairs. Every ``save_every`` steps
and at the end it writes an atomic checkpoint (weights, optimiser, step, RNG, configs); running the same
command again resumes from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
import torch

from dualmanip.geometric.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from dualmanip.geometric.network import CorrespondenceNet, NetConfig
from dualmanip.geometric.training import dataset as ds
from dualmanip.geometric.training.losses import LossWeights, total_loss
from dualmanip.geometric.training.samples import SampleConfig, ViewSampler, stack_views, template_edges


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 1500
    batch_pairs: int = 4
    lr: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    save_every: int = 100
    threads: int = 2
    dataset: ds.DatasetConfig = field(default_factory=ds.DatasetConfig)
    samples: SampleConfig = field(default_factory=SampleConfig)
    net: NetConfig = field(default_factory=NetConfig)
    weights: LossWeights = field(default_factory=LossWeights)

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        return d


def dataset_path(obj: str, root: Path = Path("outputs/data")) -> Path:
    return root / f"{obj.replace(' ', '_')}.npz"


def canonical_error_mm(out_Z: torch.Tensor, Z_gt: torch.Tensor, scale_m: float) -> float:
    return float((out_Z - Z_gt).norm(dim=-1).median()) * scale_m * 1e3


def _sampler(task: str, cfg: TrainConfig, data_root: Path, on_data: Callable[[int, int], None] | None) -> ViewSampler:
    dpath = dataset_path(ds.object_of_task(task), data_root)
    arrays = (
        ds.load(dpath) if dpath.exists() else ds.save(ds.generate(task, cfg.dataset, on_data), dpath) and ds.load(dpath)
    )
    # save() returns its path (truthy), so either branch gives load()'s dict.
    return ViewSampler(cast(dict[str, np.ndarray], arrays), cfg.samples, normals=cfg.net.normals)


def train(
    task: str | Sequence[str],
    ckpt_path: Path,
    cfg: TrainConfig = TrainConfig(),
    *,
    data_root: Path | Sequence[Path] = Path("outputs/data"),
    category: str | None = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
    on_data: Callable[[int, int], None] | None = None,
) -> Checkpoint:
    """One object's network (``task``: its task), or with ``category`` one network for several instances
    (``task``: a task of each, ``data_root``: one folder each); each step's pairs come from one instance,
    drawn at random, against that instance's own template."""
    torch.set_num_threads(cfg.threads)
    tasks = [task] if isinstance(task, str) else list(task)
    roots = [data_root] * len(tasks) if isinstance(data_root, Path) else list(data_root)
    if category is None and len(tasks) != 1:
        raise ValueError("several tasks train one network only as a category (pass category=NAME)")
    obj = category or ds.object_of_task(tasks[0])
    samplers = []
    for i, (t, root) in enumerate(zip(tasks, roots, strict=True)):
        # one progress count over every instance's frames
        each = None if on_data is None else (lambda j, n, i=i: on_data(i * n + j, n * len(tasks)))
        samplers.append(_sampler(t, cfg, root, each))
    refs = [
        (s.P_ref.unsqueeze(0), s.N_ref.unsqueeze(0) if cfg.net.normals else None, template_edges(s.P_ref))
        for s in samplers
    ]
    sampler = samplers[0]
    P_ref, N_ref, edges = refs[0]
    torch.manual_seed(cfg.seed)
    net = CorrespondenceNet(cfg.net)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=max(cfg.steps, 2), pct_start=0.1)
    step, metrics = 0, {}
    rng = np.random.default_rng(cfg.seed)
    if ckpt_path.exists():
        ck = load_checkpoint(ckpt_path, expect_object=obj)
        if (
            ck.train_config.get("steps") != cfg.steps
            or ck.train_config.get("seed") != cfg.seed
            or ck.net.cfg != cfg.net
        ):
            from dualmanip.errors import ConfigError

            raise ConfigError(
                f"{ckpt_path} was trained with another config; pass a new --out or delete it to start over"
            )
        net.load_state_dict(ck.net.state_dict())
        if ck.optimizer_state:
            opt.load_state_dict(ck.optimizer_state["opt"])
            sched.load_state_dict(ck.optimizer_state["sched"])
            rng.bit_generator.state = ck.optimizer_state["rng"]
            torch.set_rng_state(ck.optimizer_state["torch_rng"])
        step, metrics = ck.step, ck.metrics
    net.train()

    def checkpoint() -> Checkpoint:
        state = {
            "opt": opt.state_dict(),
            "sched": sched.state_dict(),
            "rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }
        extra: dict[str, object] = {"task": tasks[0]}
        if category is not None:
            extra = {"category": category, "tasks": tasks, "instances": [s.template.name for s in samplers]}
        ck = Checkpoint(
            obj, net, samplers[0].template, step, cfg.to_dict(), cfg.weights.to_dict(), metrics, state, extra
        )
        save_checkpoint(ck, ckpt_path)
        return ck

    while step < cfg.steps:
        if len(samplers) > 1:  # a category: this step's instance (one object's run draws nothing here)
            k = int(rng.integers(len(samplers)))
            sampler, (P_ref, N_ref, edges) = samplers[k], refs[k]
        batch = [sampler.pair(rng) for _ in range(cfg.batch_pairs)]
        vs, vt = stack_views([b[0] for b in batch]), stack_views([b[1] for b in batch])
        pairs = torch.cat([b[2] for b in batch])
        P = P_ref.expand(cfg.batch_pairs, -1, -1)
        # The template is shared by the whole batch: encode it once.
        F_ref, g_ref = net.encode(P_ref, N_ref)
        ref = (F_ref.expand(cfg.batch_pairs, -1, -1), g_ref.expand(cfg.batch_pairs, -1))
        out_s = net(P, vs.P, ref_features=ref, obs_normals=vs.normals)
        out_t = net(P, vt.P, ref_features=ref, obs_normals=vt.normals)
        loss, logs = total_loss(out_s, out_t, vs, vt, pairs, P, edges, cfg.weights)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        sched.step()
        step += 1
        logs["canon_err_mm"] = canonical_error_mm(out_t.Z.detach(), vt.Z_gt, sampler.template.scale_m)
        metrics = {k: round(v, 5) for k, v in logs.items()}
        if step % cfg.save_every == 0 or step == cfg.steps:
            checkpoint()
        if on_step is not None:
            on_step(step, metrics)
    net.eval()
    return checkpoint()
