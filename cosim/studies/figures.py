"""Figures of a study, mirroring the paper's: tracking, 3-D path, control effort, L2 error;
and the pictures of the arm (:mod:`cosim.studies.pictures`): its backbone at a few instants
and an animation of one run.

``traces[controller] = (columns, data)`` with the columns time, plant.tip[1..3],
trajectory.tip_d[1..3], controller.tau[1..3n], plant.q[1..3n], tip_error (signal names as
everywhere else; :func:`cosim.studies.paper.trace_columns`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.runtime.outputs import save_figure
from cosim.studies import pictures

LABELS = {"kinematic": "kinematic", "pdfl": "PD+FL", "pdfl_hc": "PD+FL + hyst. comp.",
          "passivity": "passivity", "adaptive": "adaptive passivity",
          "adaptive_sigma": "adaptive + sigma-mod."}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _get(trace, name):
    columns, data = trace
    return data[:, columns.index(name)]


def study_figures(number: int, title: str, traces: dict, out: Path,
                  sections: int = 1) -> list[Path]:
    """The study's figures into ``out`` (an arm of ``sections`` sections); their paths."""
    plt = _plt()
    out = Path(out)
    paths = []
    first = next(iter(traces.values()))
    t = _get(first, "time")

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for i, axis in enumerate("xyz"):
        ax = axes[i]
        ax.plot(t, 1e3 * _get(first, f"trajectory.tip_d[{i + 1}]"), "k--", lw=1.2,
                label="target")
        for controller, trace in traces.items():
            ax.plot(_get(trace, "time"), 1e3 * _get(trace, f"plant.tip[{i + 1}]"), lw=1,
                    label=LABELS.get(controller, controller))
        ax.set_ylabel(f"tip {axis} (mm)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Study {number}: {title} - tip tracking")
    fig.tight_layout()
    paths.append(_save(fig, out / f"study{number}_tracking.png", plt))

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*(1e3 * _get(first, f"trajectory.tip_d[{i}]") for i in (1, 2, 3)), "k--", lw=1.2,
            label="target")
    for controller, trace in traces.items():
        ax.plot(*(1e3 * _get(trace, f"plant.tip[{i}]") for i in (1, 2, 3)), lw=0.8,
                label=LABELS.get(controller, controller))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(fontsize=8)
    ax.set_title(f"Study {number}: tip paths")
    paths.append(_save(fig, out / f"study{number}_path3d.png", plt))

    paths.append(_save(effort_figure(number, traces, sections), out / f"study{number}_effort.png",
                       plt))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for controller, trace in traces.items():
        ax.semilogy(_get(trace, "time"), np.maximum(_get(trace, "tip_error"), 1e-9), lw=0.9,
                    label=LABELS.get(controller, controller))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|tip - tip_d| (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(f"Study {number}: time-varying L2 tip error")
    fig.tight_layout()
    paths.append(_save(fig, out / f"study{number}_error.png", plt))
    return paths


def study_pictures(number: int, title: str, traces: dict, out: Path, sections: int = 1,
                   pictured: str | None = None,
                   instants: tuple[float, ...] = pictures.DEFAULT_INSTANTS,
                   fps: float = pictures.DEFAULT_FPS) -> list[Path]:
    """The pictures of the arm into ``out``, of the run of ``pictured`` (default
    :func:`pictures.pictured_controller`: the lowest steady RMS): its backbone at
    ``instants`` (s), ``study<N>_backbone.png``, and the animation of the run at ``fps``
    frames per simulated second, ``study<N>_<controller>.gif``; their paths."""
    plt = _plt()
    out = Path(out)
    pictured = pictured or pictures.pictured_controller(traces)
    fig, _ = pictures.backbone_figure(traces[pictured], number, title, pictured, sections,
                                      instants)
    paths = [_save(fig, out / f"study{number}_backbone.png", plt)]
    animation = pictures.backbone_animation(traces[pictured], number, pictured, sections, fps)
    paths.append(pictures.save_animation(animation, out / f"study{number}_{pictured}.gif"))
    return paths


def effort_figure(number: int, traces: dict, sections: int = 1):
    """The actuator forces of every controller: one row per actuator (section k's tau[j],
    the 3 k actuators of the arm from the base up), the transient (0-0.3 s) on the left and
    the whole run on the right; the most chattering controller drawn first, behind."""
    plt = _plt()
    N = 3 * sections
    first = next(iter(traces.values()))
    t = _get(first, "time")
    fig, axes = plt.subplots(N, 2, figsize=(11, 8 if N == 3 else 2.1 * N + 1.2),
                             sharey="row", sharex="col", squeeze=False)
    # the most chattering force first, so that it stays behind the smooth ones
    by_chatter = sorted(traces.items(), key=lambda kv: -float(np.std(np.diff(
        np.column_stack([_get(kv[1], f"controller.tau[{i}]") for i in range(1, N + 1)]),
        axis=0))))
    colours = {c: f"C{k}" for k, c in enumerate(traces)}
    for i in range(N):
        for col, (lo, hi) in enumerate(((0.0, 0.3), (t[0], t[-1]))):
            ax = axes[i, col]
            for controller, trace in by_chatter:
                tt = _get(trace, "time")
                keep = (tt >= lo) & (tt <= hi)
                ax.plot(tt[keep], _get(trace, f"controller.tau[{i + 1}]")[keep], lw=0.8,
                        color=colours[controller], label=LABELS.get(controller, controller))
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"tau[{i + 1}] (N)" if sections == 1 else
                              f"s{i // 3 + 1} tau[{i % 3 + 1}]\n= tau[{i + 1}] (N)")
    axes[0, 0].set_title("transient (0-0.3 s)")
    axes[0, 1].set_title("whole run")
    axes[0, 1].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    arm = "" if sections == 1 else f" ({sections} sections, section 1 at the base)"
    fig.suptitle(f"Study {number}: control effort{arm}")
    fig.tight_layout()
    return fig


def _save(fig, path: Path, plt) -> Path:
    save_figure(fig, path, dpi=110)  # atomic: never a half-written PNG
    plt.close(fig)
    return path
