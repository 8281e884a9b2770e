"""Benchmark figures (matplotlib, PNG, no display needed): success rate per cell, latency distributions."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dualmanip.bench.store import EpisodeRow
from dualmanip.bench.tables import LABEL, LATENCY_METHODS, TASK_LABEL, latencies


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colour(method: str) -> str:
    """One colour per method in every panel (matplotlib's default cycle, in LABEL's order)."""
    names = list(LABEL)
    return f"C{names.index(method) if method in names else len(names)}"


def success_plot(rows: Sequence[EpisodeRow], path: Path) -> Path:
    """One panel per setting: grouped bars (task × method), success rate with the trial count on top."""
    plt = _plt()
    settings = [s for s in ("static", "single-change", "continuous") if any(r.setting == s for r in rows)]
    fig, axes = plt.subplots(1, max(1, len(settings)), figsize=(5.5 * max(1, len(settings)), 4.2), squeeze=False)
    for ax, s in zip(axes[0], settings, strict=False):
        sub = [r for r in rows if r.setting == s]
        tasks = [t for t in TASK_LABEL if any(r.task == t for r in sub)]
        methods = [m for m in LABEL if any(r.method == m for r in sub)]
        w = 0.8 / max(1, len(methods))
        for j, m in enumerate(methods):
            k = np.array([sum(r.success for r in sub if r.task == t and r.method == m) for t in tasks], float)
            n = np.array([sum(1 for r in sub if r.task == t and r.method == m) for t in tasks], float)
            rate = np.divide(k, n, out=np.zeros_like(k), where=n > 0)
            x = np.arange(len(tasks)) + (j - (len(methods) - 1) / 2) * w
            ax.bar(x, 100 * rate, w, label=LABEL[m], color=_colour(m))
            for xi, ki, ni in zip(x, k, n, strict=True):
                if ni:
                    ax.text(xi, 100 * ki / ni + 1, f"{int(ki)}/{int(ni)}", ha="center", va="bottom", fontsize=6)
        ax.set_xticks(np.arange(len(tasks)), [TASK_LABEL[t].replace(" ", "\n") for t in tasks], fontsize=8)
        ax.set_ylim(0, 125)
        ax.set_ylabel("success (%)")
        ax.set_title(s)
        ax.legend(fontsize=7, loc="upper center", ncol=3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def latency_plot(rows: Sequence[EpisodeRow], path: Path) -> Path:
    """Adaptation latency per method under a single change (log scale), every adaptation one sample."""
    plt = _plt()
    lat = latencies(rows)
    methods = [m for m in LATENCY_METHODS if len(lat.get(m, ()))]
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    if methods:
        box = ax.boxplot([lat[m] * 1e3 for m in methods], showfliers=True, patch_artist=True)
        for patch, m in zip(box["boxes"], methods, strict=True):
            patch.set_facecolor(_colour(m))
        ax.set_xticks(range(1, len(methods) + 1), [LABEL[m] for m in methods], fontsize=8)
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no single-change adaptations stored", ha="center", transform=ax.transAxes)
    ax.set_ylabel("adaptation latency (ms, log)")
    ax.set_title("Adaptation latency under a single change")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
