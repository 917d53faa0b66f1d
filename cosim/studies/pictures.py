"""Pictures of the arm: its whole backbone, every section, at instants of a study's run.

For an arm of n sections a user wants to see the shape, not only the tip (issue 20, point 2).
Everything here is a function of one run's trace ``(columns, data)`` (the study's
:func:`cosim.studies.paper.trace_columns`: time, plant.tip[1..3], trajectory.tip_d[1..3],
controller.tau[1..3n], plant.q[1..3n], tip_error): the backbone is recomputed from the
actuator lengths ``plant.q`` by :meth:`softarm.sections.ChainDynamics.backbone` (MODEL.md,
"Arms of several sections": section k's base is section k-1's tip).

- :func:`backbones`: the backbone's world positions (m) at chosen instants (data, no figure);
- :func:`backbone_figure`: the backbone at a few instants (each section its own colour,
  light to dark in time, the joints marked) with the tip's path and its target, in 3-D,
  side view (x-z) and top view (x-y), mm, equal aspect;
- :func:`backbone_animation`: the backbone moving, the tip's trail, the target, a time
  stamp; :func:`save_animation` writes it as a GIF (matplotlib's PillowWriter);
- :func:`pictured_controller`: which controller of a study the pictures show.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: the instants (s) of the backbone figure; those past the run's end are left out
DEFAULT_INSTANTS: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
#: frames per simulated second of the animation (and of the GIF's playback: real time)
DEFAULT_FPS = 10.0
#: resolution (dots per inch) of the animation's frames
ANIMATION_DPI = 100
#: slices drawn per section (xi = 0 .. 1) in the figure and in the animation's small frames
SLICES, ANIMATION_SLICES = 25, 13
#: at most this many points of the tip's trail are drawn per frame (the run's samples, thinned
#: evenly: 10 s at 1 ms is 10001 of them, each projected again in every frame)
TRAIL_POINTS = 1000
#: the steady window's start (s) by which :func:`pictured_controller` chooses
#: (paper.TRANSIENT_END: the metrics' rms_steady_m)
STEADY_FROM = 2.0

Trace = tuple[Sequence[str], np.ndarray]


@dataclass(frozen=True)
class Backbones:
    """The backbone of an arm of n sections at F samples of a run.

    ``rows``: the samples' rows in the trace; ``times`` (s) their times; ``xi`` the S slices
    of every section; ``positions`` (F, n, S, 3): world positions (m) of section k's slice
    xi at each sample (k = 0 at the base); ``tips`` (F, 3): the recorded tip
    (``plant.tip``) at the samples.
    """

    rows: np.ndarray
    times: np.ndarray
    xi: np.ndarray
    positions: np.ndarray
    tips: np.ndarray

    @property
    def joints(self) -> np.ndarray:
        """(F, n, 3): the tip of every section (m): the joints between sections, then the
        arm's tip."""
        return self.positions[:, :, -1]


def column(trace: Trace, name: str) -> np.ndarray:
    """One column of a trace."""
    columns, data = trace
    return np.asarray(data)[:, list(columns).index(name)]


def _vector(trace: Trace, name: str, size: int) -> np.ndarray:
    return np.column_stack([column(trace, f"{name}[{i}]") for i in range(1, size + 1)])


def sample_rows(t: np.ndarray, instants: Sequence[float]) -> np.ndarray:
    """The rows of the samples nearest to each of ``instants`` (s) within the run
    (t[0] .. t[-1], to a nanosecond); instants outside it are left out, repeats once."""
    t = np.asarray(t, dtype=float)
    rows: list[int] = []
    for s in instants:
        if not t[0] - 1e-9 <= s <= t[-1] + 1e-9:
            continue
        i = int(np.clip(np.searchsorted(t, s), 1, t.size - 1)) if t.size > 1 else 0
        if t.size > 1 and abs(t[i - 1] - s) <= abs(t[i] - s):
            i -= 1
        if i not in rows:
            rows.append(i)
    return np.array(rows, dtype=int)


def frame_times(t0: float, t_end: float, fps: float = DEFAULT_FPS) -> np.ndarray:
    """The animation's instants: t0, t0 + 1/fps, ... up to t_end (s) inclusive, so
    ``floor((t_end - t0) fps) + 1`` frames (101 for 10 s at 10 per second)."""
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps = {fps!r} must be a positive number (frames per simulated s)")
    count = int(math.floor((t_end - t0) * fps + 1e-9)) + 1
    return t0 + np.arange(max(count, 1)) / fps


def _chain(sections: int, arm=None):
    """The model whose backbone is drawn: ``arm`` (a SectionedArm) or ``sections`` default
    sections, with the kernels run plainly (a picture needs a few hundred backbones: the
    plain kernels give the compiled ones' floats without loading them)."""
    from softarm import kernels
    from softarm.sections import ChainDynamics, SectionedArm

    arm = arm if arm is not None else SectionedArm.uniform(sections)
    if arm.n != sections:
        raise ValueError(f"the arm has {arm.n} sections, the trace {sections}")
    return ChainDynamics(arm, kernels.plain())


def backbones(trace: Trace, instants: Sequence[float], sections: int = 1, arm=None,
              slices: int = SLICES) -> Backbones:
    """The backbone at the samples nearest to ``instants`` (s; :func:`sample_rows`) from the
    trace's actuator lengths ``plant.q[1..3n]``: ``arm`` is the run's SectionedArm (default
    ``SectionedArm.uniform(sections)``: the studies' arm)."""
    chain = _chain(sections, arm)
    t = column(trace, "time")
    rows = sample_rows(t, instants)
    q = _vector(trace, "plant.q", 3 * sections)
    xi = np.linspace(0.0, 1.0, slices)
    positions = np.empty((rows.size, sections, slices, 3))
    for f, row in enumerate(rows):
        positions[f] = chain.backbone(q[row], xi)[0]
    return Backbones(rows=rows, times=t[rows], xi=xi, positions=positions,
                     tips=_vector(trace, "plant.tip", 3)[rows])


def pictured_controller(traces: dict[str, Trace], steady_from: float = STEADY_FROM) -> str:
    """The controller a study's pictures show: the one with the lowest RMS tip error over
    t >= ``steady_from`` (the metrics' steady window; the whole run when it ends before),
    the first in ``traces``' order on a tie."""
    def rms(trace: Trace) -> float:
        t, error = column(trace, "time"), column(trace, "tip_error")
        window = t >= steady_from
        e = error[window] if window.any() else error
        value = float(np.sqrt(np.mean(e**2)))
        return value if math.isfinite(value) else math.inf

    return min(traces, key=lambda c: rms(traces[c]))


def section_colour(k: int, shade: float = 1.0) -> tuple[float, float, float]:
    """Section k's colour (k = 0 at the base: matplotlib's C0, C1, ...) mixed with white:
    ``shade`` 1 is the full colour, 0 white."""
    from matplotlib.colors import to_rgb

    return tuple(1.0 - shade * (1.0 - c) for c in to_rgb(f"C{k % 10}"))


def _shades(count: int, lightest: float = 0.25) -> np.ndarray:
    """Light to dark over ``count`` instants (the last at full colour)."""
    return np.linspace(lightest, 1.0, count) if count > 1 else np.ones(count)


def _equal_3d(ax, points: np.ndarray) -> None:
    """Limits of a cube around ``points`` (mm) and a cubic box: equal aspect in 3-D."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.locator_params(nbins=5)  # fewer ticks: a 3-D axes' tick labels are most of its drawing


def _label(controller: str) -> str:
    from cosim.studies.figures import LABELS

    name = LABELS.get(controller, controller)
    return name if name == controller else f"{name} ({controller})"


def _arm_text(sections: int) -> str:
    return "1 section" if sections == 1 else f"{sections} sections"


def backbone_figure(trace: Trace, number: int, title: str, controller: str,
                    sections: int = 1, instants: Sequence[float] = DEFAULT_INSTANTS,
                    arm=None):
    """The backbone of one run at ``instants`` (s) beside the tip's path and its target:
    3-D, side view (x-z) and top view (x-y), in mm with equal aspect; each section its own
    colour, light (early) to dark (late), its tip (a joint, or the arm's tip) marked.

    Returns (figure, :class:`Backbones` drawn). Each drawn backbone line has the gid
    ``backbone <f> <k>`` (instant f, section k from 0) in every view, its joint marker
    ``joint <f> <k>``.
    """
    from cosim.studies.figures import _plt

    plt = _plt()
    drawn = backbones(trace, instants, sections, arm)
    tip = 1e3 * _vector(trace, "plant.tip", 3)
    target = 1e3 * _vector(trace, "trajectory.tip_d", 3)
    fig = plt.figure(figsize=(15, 5.6))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    side = fig.add_subplot(1, 3, 2)
    top = fig.add_subplot(1, 3, 3)
    views = ((ax3, (0, 1, 2)), (side, (0, 2)), (top, (0, 1)))
    for ax, axes in views:
        ax.plot(*target[:, axes].T, color="0.45", ls="--", lw=1.0, label="target")
        ax.plot(*tip[:, axes].T, color="k", lw=0.8, label="tip path")
        ax.plot(*np.zeros((1, len(axes))).T, "ks", ms=5, label="base")
    for f, shade in enumerate(_shades(len(drawn.rows))):
        for k in range(sections):
            colour = section_colour(k, shade)
            points = 1e3 * drawn.positions[f, k]
            for ax, axes in views:
                ax.plot(*points[:, axes].T, color=colour, lw=2.2, gid=f"backbone {f} {k}",
                        solid_capstyle="round")
                ax.plot(*points[-1:, axes].T, "o", color=colour, mec="k", mew=0.6, ms=5,
                        gid=f"joint {f} {k}")
    _equal_3d(ax3, np.vstack([tip, target, 1e3 * drawn.positions.reshape(-1, 3),
                              np.zeros((1, 3))]))
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    ax3.set_title("3-D")
    for ax, (h, v), name in ((side, ("x", "z"), "side view (x-z)"),
                             (top, ("x", "y"), "top view (x-y)")):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{h} (mm)")
        ax.set_ylabel(f"{v} (mm)")
        ax.grid(alpha=0.3)
        ax.set_title(name)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=section_colour(k), lw=2.2,
                      label=f"section {k + 1}" + (" (base)" if k == 0 and sections > 1 else ""))
               for k in range(sections)]
    handles += [Line2D([], [], ls="", marker="o", color="0.6", mec="k", mew=0.6,
                       label="section tips (joints)" if sections > 1 else "tip"),
                Line2D([], [], color="k", lw=0.8, label="tip path"),
                Line2D([], [], color="0.45", ls="--", lw=1.0, label="target"),
                Line2D([], [], ls="", marker="s", color="k", label="base")]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8,
               frameon=False)
    times = ", ".join(f"{t:g}" for t in drawn.times)
    fig.suptitle(f"Study {number}: {title} - backbone of {_label(controller)}, "
                 f"{_arm_text(sections)}\nat t = {times} s (light to dark)")
    # fixed margins: tight_layout would draw the whole figure once more (0.4 of its cost)
    fig.subplots_adjust(left=0.03, right=0.98, bottom=0.14, top=0.85, wspace=0.22)
    return fig, drawn


@dataclass
class Animation:
    """An animation of the backbone on ``figure``: ``draw(i)`` puts frame i on it and returns
    the artists it changed (``lines[k]``, ``joints[k]``: section k's backbone and tip
    marker), ``frames`` are the :class:`Backbones` drawn, ``fps`` frames per simulated
    second; :func:`save_animation` writes it."""

    figure: Any
    frames: Backbones
    fps: float
    draw: Callable[[int], list]
    lines: list
    joints: list


def backbone_animation(trace: Trace, number: int, controller: str, sections: int = 1,
                       fps: float = DEFAULT_FPS, arm=None,
                       size: tuple[float, float] = (4.4, 4.0)) -> Animation:
    """The backbone moving over the run (3-D, mm, equal aspect), frames at
    :func:`frame_times` (``fps`` per simulated second), with the tip's trail up to the frame,
    the target (its path dashed, its current point a cross) and a time stamp."""
    from cosim.studies.figures import _plt

    plt = _plt()
    t = column(trace, "time")
    frames = backbones(trace, frame_times(float(t[0]), float(t[-1]), fps), sections, arm,
                       ANIMATION_SLICES)
    tip = 1e3 * _vector(trace, "plant.tip", 3)
    thin = max(1, -(-t.size // TRAIL_POINTS))  # every thin-th sample of the trail
    target = 1e3 * _vector(trace, "trajectory.tip_d", 3)
    fig = plt.figure(figsize=size)
    ax = fig.add_subplot(projection="3d")
    ax.plot(*target.T, color="0.6", ls="--", lw=0.8)
    ax.plot([0], [0], [0], "ks", ms=4)
    trail, = ax.plot([], [], [], color="k", lw=0.8)
    goal, = ax.plot([], [], [], "x", color="crimson", ms=7, mew=1.6)
    lines = [ax.plot([], [], [], color=section_colour(k), lw=2.5, gid=f"backbone {k}")[0]
             for k in range(sections)]
    joints = [ax.plot([], [], [], "o", color=section_colour(k), mec="k", mew=0.5, ms=4,
                      gid=f"joint {k}")[0] for k in range(sections)]
    stamp = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize=9)
    _equal_3d(ax, np.vstack([tip, target, 1e3 * frames.positions.reshape(-1, 3),
                             np.zeros((1, 3))]))
    ax.set_xlabel("x (mm)", fontsize=8, labelpad=-4)
    ax.set_ylabel("y (mm)", fontsize=8, labelpad=-4)
    ax.set_zlabel("z (mm)", fontsize=8, labelpad=-4)
    ax.tick_params(labelsize=7, pad=-2)
    ax.set_title(f"Study {number}: {_label(controller)}, {_arm_text(sections)}", fontsize=9)
    fig.subplots_adjust(left=0.0, right=0.95, bottom=0.02, top=0.93)

    def draw(i: int) -> list:
        row = frames.rows[i]
        for k in range(sections):
            points = 1e3 * frames.positions[i, k]
            lines[k].set_data_3d(*points.T)
            joints[k].set_data_3d(*points[-1:].T)
        trail.set_data_3d(*np.vstack([tip[:row:thin], tip[row]]).T)
        goal.set_data_3d(*target[row:row + 1].T)
        stamp.set_text(f"t = {frames.times[i]:5.2f} s")
        return [trail, goal, *lines, *joints, stamp]

    return Animation(fig, frames, fps, draw, lines, joints)


def _canvas_writer():
    """matplotlib's PillowWriter taking each frame from the canvas as it stands (drawn by
    blitting: the still background once, the moving artists per frame) instead of redrawing
    the whole figure per frame (the 3-D axes' ticks and labels cost ten times the arm), each
    frame mapped onto one palette, ``palette`` (the GIF writer's default, a median cut per
    frame, costs six times the drawing)."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class CanvasPillowWriter(PillowWriter):
        palette = None  # a "P" image whose palette every frame takes

        def canvas_image(self):
            canvas = self.fig.canvas
            size = canvas.get_width_height(physical=True)
            return Image.frombuffer("RGBA", size, canvas.buffer_rgba(), "raw", "RGBA", 0,
                                    1).convert("RGB")

        def grab_frame(self, **savefig_kwargs) -> None:
            self._frames.append(self.canvas_image().quantize(palette=self.palette,
                                                             dither=Image.Dither.NONE))

    return CanvasPillowWriter


def save_animation(animation: Animation, path: str | Path, dpi: int = ANIMATION_DPI) -> Path:
    """The animation as a GIF at ``path`` (one frame per ``animation.draw``, played back at
    the simulated pace), written through a temporary file and renamed (never a half-written
    GIF); closes its figure."""
    import os
    import tempfile

    from PIL.Image import Quantize

    from cosim.studies.figures import _plt

    path = Path(path)
    fig = animation.figure
    fig.set_dpi(dpi)
    canvas = fig.canvas
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".gif", dir=path.parent)
    os.close(fd)
    try:
        writer = _canvas_writer()(fps=animation.fps)
        with writer.saving(fig, tmp, dpi):
            canvas.draw()  # the still parts (the moving artists are empty until drawn)
            background = canvas.copy_from_bbox(fig.bbox)
            count = len(animation.frames.rows)
            # the palette of the last frame (every colour there: the whole trail, the arm)
            for artist in animation.draw(count - 1):
                fig.draw_artist(artist)
            writer.palette = writer.canvas_image().quantize(256, method=Quantize.FASTOCTREE)
            for i in range(count):
                canvas.restore_region(background)
                for artist in animation.draw(i):
                    fig.draw_artist(artist)
                writer.grab_frame()
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        _plt().close(fig)
    return path
