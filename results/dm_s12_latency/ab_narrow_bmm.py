"""Paired latency comparison in one process, on the same frames: the tracker's padded template read-out
(`tracker._narrow_bmm`, "new") against a plain ``A @ B`` ("old"), alternating four rounds of 40 updates.

    MUJOCO_GL=egl .venv/bin/python results/dm_s12_latency/ab_narrow_bmm.py ultraman_toy

Prints each round's adaptation latency median (ms) and the encoder / Sinkhorn / rigid stage medians
(`ab_narrow_bmm_toy.txt` holds one run's output)."""

import functools
import sys

import torch

import dualmanip.geometric.latency as latency
import dualmanip.geometric.tracker as tracker
from dualmanip.geometric.checkpoint import default_path, load_checkpoint

TASKS = {"block_fish": "block-placement", "ultraman_toy": "toy-positioning"}


def plain_bmm(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    return A @ B


def main(obj: str) -> None:
    ck = load_checkpoint(default_path(obj))
    latency.make_sequences = functools.cache(latency.make_sequences)  # render the frames once, reuse them
    variants = (("old", plain_bmm), ("new", tracker._narrow_bmm))
    for _ in range(4):
        for name, fn in variants:
            tracker._narrow_bmm = fn
            d = latency.measure(ck, TASKS[obj], "single-change", updates=40)
            stages = {k: v["median_ms"] for k, v in d["stages"].items() if k in ("encoder", "sinkhorn", "rigid")}
            print(name, d["adaptation_latency"]["median_ms"], stages, flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
