"""Figures of a campaign (PNG in DIR):

    distributions.png          each metric's distribution per controller (box plots, ok runs)
    sobol.png                  S1 and ST of rms_steady_m per parameter and controller, 95 % CI
    rms_steady_vs_parameters.png   rms_steady_m against each drawn parameter, per controller
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cosim.studies.figures import LABELS, _plt

from .runner import OK
from .summary import RANKED


def _label(c: str) -> str:
    return LABELS.get(c, c)


def distributions(runs: pd.DataFrame, controllers: list[str], metrics: list[str],
                  out: Path) -> Path:
    plt = _plt()
    ok = runs[runs["status"] == OK]
    cols = 3
    rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, m in zip(axes.flat, metrics):
        data = [ok.loc[ok["controller"] == c, m].to_numpy(dtype=float) for c in controllers]
        data = [d[np.isfinite(d)] for d in data]
        if any(d.size for d in data):
            ax.boxplot([d if d.size else [np.nan] for d in data], whis=(5, 95))
        ax.set_xticks(range(1, len(controllers) + 1), [_label(c) for c in controllers],
                      rotation=20, fontsize=8)
        ax.set_title(m, fontsize=9)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle("Metric distributions over the campaign (whiskers 5-95 %)")
    fig.tight_layout()
    path = out / "distributions.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sobol_bars(table: pd.DataFrame, out: Path) -> Path:
    plt = _plt()
    controllers = list(dict.fromkeys(table["controller"]))
    params = list(dict.fromkeys(table["parameter"]))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    width = 0.8 / max(len(controllers), 1)
    x = np.arange(len(params))
    for ax, key in zip(axes, ("S1", "ST")):
        for i, c in enumerate(controllers):
            rows = table[table["controller"] == c].set_index("parameter").loc[params]
            ax.bar(x + (i - (len(controllers) - 1) / 2) * width, rows[key], width,
                   yerr=rows[f"{key}_conf"], capsize=3, label=_label(c))
        ax.set_xticks(x, params, rotation=20)
        ax.set_title(f"{key} of {RANKED}")
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "sobol.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def against_parameters(runs: pd.DataFrame, controllers: list[str], factors: list[str],
                       out: Path, metric: str = RANKED) -> Path:
    plt = _plt()
    ok = runs[runs["status"] == OK]
    fig, axes = plt.subplots(1, len(factors), figsize=(4 * len(factors), 3.5), squeeze=False)
    for ax, name in zip(axes.flat, factors):
        for c in controllers:
            mine = ok[ok["controller"] == c]
            ax.scatter(mine[name], mine[metric], s=6, alpha=0.6, label=_label(c))
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        if (ok[metric] > 0).any():
            ax.set_yscale("log")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / f"{metric.removesuffix('_m')}_vs_parameters.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
