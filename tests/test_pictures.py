"""The pictures of the arm (issue 20, point 2): the backbone figure and the animation of a
study, after short real studies (through the FMUs and the master) of 2 sections and of 1.

What is drawn is read from the plotting functions' data and the figure's artists (never from
pixels) and checked against the model: ``ChainDynamics.backbone`` at the instants' actuator
lengths, and the sections chained by hand from one-section backbones (section k's base at
section k-1's tip, MODEL.md "Arms of several sections").
"""

import csv
import json

import matplotlib
import numpy as np
import pytest
from PIL import Image

from cosim.studies import pictures
from cosim.studies.figures import effort_figure
from cosim.studies.paper import read_metrics, run_study, trace_columns
from softarm.sections import ChainDynamics, SectionedArm

STOP = 0.5  # s: instants 0, 0.25, 0.5 of the default ones; 6 frames at 10 per second
FRAMES = 6
TOL = 1e-12  # m


@pytest.fixture(scope="module")
def two_sections(fmus_2s, tmp_path_factory):
    """Study 1 of a 2-section arm, kinematic and PD+FL, 0.5 s."""
    fmus = fmus_2s
    out = tmp_path_factory.mktemp("study_2s")
    run_study(1, out, controllers=["kinematic", "pdfl"], fmu_dir=fmus, stop=STOP, jobs=1,
              verbose=False, sections=2)
    return out


@pytest.fixture(scope="module")
def one_section(built_fmus, tmp_path_factory):
    """Study 3 of the paper's arm, passivity only, 0.5 s."""
    out = tmp_path_factory.mktemp("study_1s")
    run_study(3, out, controllers=["passivity"], fmu_dir=built_fmus, stop=STOP, jobs=1,
              verbose=False)
    return out


@pytest.fixture(autouse=True)
def close_figures():
    yield
    matplotlib.pyplot.close("all")


def read_trace(path, sections):
    """The study's trace of one run, from its CSV (the floats the study drew from)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        data = np.array([[float(x) for x in row] for row in reader])
    columns = trace_columns(sections)
    return columns, data[:, [header.index(c) for c in columns]]


def chained_by_hand(q, xi, sections):
    """World positions (n, S, 3) of the slices xi: each section's one-section backbone
    (``SectionedArm.uniform(1)``) put on the tip frame of the one below."""
    one = ChainDynamics(SectionedArm.uniform(1))
    base, R = np.zeros(3), np.eye(3)
    out = []
    for k in range(sections):
        P, Rk = one.backbone(q[3 * k:3 * k + 3], xi)
        out.append(base + P[0] @ R.T)
        base, R = base + R @ P[0, -1], R @ Rk[0, -1]
    return np.array(out)


def check_drawn(positions, rows, trace, sections, xi):
    """The positions drawn at the trace's rows are the model's backbone there."""
    columns, data = trace
    q = data[:, [columns.index(f"plant.q[{i}]") for i in range(1, 3 * sections + 1)]]
    tip = data[:, [columns.index(f"plant.tip[{i}]") for i in (1, 2, 3)]]
    chain = ChainDynamics(SectionedArm.uniform(sections))
    for f, row in enumerate(rows):
        expected = chain.backbone(q[row], xi)[0]
        np.testing.assert_allclose(positions[f], expected, rtol=0, atol=TOL)
        np.testing.assert_allclose(positions[f], chained_by_hand(q[row], xi, sections),
                                   rtol=0, atol=TOL)
        for k in range(1, sections):  # section k stands on section k-1's tip
            np.testing.assert_allclose(positions[f, k, 0], positions[f, k - 1, -1], rtol=0,
                                       atol=TOL)
        np.testing.assert_allclose(positions[f, -1, -1], tip[row], rtol=0, atol=TOL)
        assert np.ptp(positions[f, 0, :, 2]) > 0.01  # a real arm, not a point


def lines_by_gid(fig):
    return {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()
            if line.get_gid()}


@pytest.mark.parametrize("sections", [2, 1])
def test_a_study_writes_the_backbone_figure_and_the_animation(two_sections, one_section,
                                                              sections):
    out, number = (two_sections, 1) if sections == 2 else (one_section, 3)
    record = json.loads((out / "runs.json").read_text())["figures"][f"study{number}"]
    pictured = record["pictured"]
    png = out / f"study{number}_backbone.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    gifs = sorted(p.name for p in out.glob("*.gif"))
    assert gifs == [f"study{number}_{pictured}.gif"]
    with Image.open(out / gifs[0]) as gif:
        assert gif.format == "GIF" and gif.n_frames == FRAMES
        assert gif.size == (440, 400)  # 4.4 x 4.0 in at 100 dpi
        assert gif.info["duration"] == 100  # ms: 10 frames per simulated second, real time
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(FRAMES - 1)
        assert (np.asarray(gif.convert("RGB")) != first).any()
    assert record["pictures_s"] > 0 and record["pictures_error"] is None


def test_the_pictured_controller_is_the_lowest_rms_of_the_run(two_sections):
    """Runs that end before 2 s: the whole run's RMS, which is rms_transient_m."""
    rows = read_metrics(two_sections / "metrics.csv")
    best = min(rows, key=lambda r: float(r["rms_transient_m"]))["controller"]
    record = json.loads((two_sections / "runs.json").read_text())["figures"]["study1"]
    assert record["pictured"] == best
    traces = {c: read_trace(two_sections / f"study1_{c}.csv", 2) for c in ("kinematic", "pdfl")}
    assert pictures.pictured_controller(traces) == best
    # with a steady window inside the run, the RMS over it decides
    t = pictures.column(traces["pdfl"], "time")
    late = {c: np.sqrt(np.mean(pictures.column(tr, "tip_error")[t >= 0.4] ** 2))
            for c, tr in traces.items()}
    assert pictures.pictured_controller(traces, steady_from=0.4) == min(late, key=late.get)


@pytest.mark.parametrize("sections", [2, 1])
def test_the_backbone_figure_draws_the_model_backbone_at_the_instants(two_sections,
                                                                      one_section, sections):
    out, number, controller = ((two_sections, 1, "pdfl") if sections == 2
                               else (one_section, 3, "passivity"))
    trace = read_trace(out / f"study{number}_{controller}.csv", sections)
    fig, drawn = pictures.backbone_figure(trace, number, "title", controller, sections)
    # the default instants within the 0.5 s run, at their samples
    np.testing.assert_array_equal(drawn.times, [0.0, 0.25, 0.5])
    assert drawn.positions.shape == (3, sections, pictures.SLICES, 3)
    check_drawn(drawn.positions, drawn.rows, trace, sections, drawn.xi)
    # and the figure's lines are those positions, in mm, in every view
    lines = lines_by_gid(fig)
    assert len(lines) == 3 * 2 * sections  # per instant and section: backbone, joint (3D)
    views = [ax for ax in fig.axes if ax.get_lines()]
    assert len(views) == 3
    for f in range(3):
        for k in range(sections):
            mm = 1e3 * drawn.positions[f, k]
            for ax in views:
                (line,) = [x for x in ax.get_lines() if x.get_gid() == f"backbone {f} {k}"]
                (joint,) = [x for x in ax.get_lines() if x.get_gid() == f"joint {f} {k}"]
                if hasattr(line, "get_data_3d"):
                    np.testing.assert_allclose(np.array(line.get_data_3d()).T, mm, rtol=0,
                                               atol=1e3 * TOL)
                    np.testing.assert_allclose(np.array(joint.get_data_3d()).T, mm[-1:],
                                               rtol=0, atol=1e3 * TOL)
                else:  # side view x-z, top view x-y
                    axes = (0, 2) if "x-z" in ax.get_title() else (0, 1)
                    np.testing.assert_allclose(np.array(line.get_data()).T, mm[:, axes],
                                               rtol=0, atol=1e3 * TOL)
            # light (early) to dark (late): the colour's distance from white grows
            shades = [1 - min(lines[f"backbone {g} {k}"].get_color()) for g in range(3)]
            assert shades == sorted(shades) and shades[0] < shades[-1]
    assert f"{sections} section" in fig.get_suptitle()


@pytest.mark.parametrize("sections", [2, 1])
def test_the_animation_draws_the_model_backbone_at_every_frame(two_sections, one_section,
                                                               sections):
    out, number, controller = ((two_sections, 1, "pdfl") if sections == 2
                               else (one_section, 3, "passivity"))
    trace = read_trace(out / f"study{number}_{controller}.csv", sections)
    animation = pictures.backbone_animation(trace, number, controller, sections, fps=10)
    frames = animation.frames
    np.testing.assert_allclose(frames.times, np.arange(FRAMES) / 10, rtol=0, atol=1e-12)
    positions = np.empty_like(frames.positions)
    for i in range(FRAMES):
        animation.draw(i)
        for k in range(sections):
            positions[i, k] = 1e-3 * np.array(animation.lines[k].get_data_3d()).T
            np.testing.assert_allclose(1e-3 * np.array(animation.joints[k].get_data_3d()).T,
                                       positions[i, k, -1:], rtol=0, atol=TOL)
    check_drawn(positions, frames.rows, trace, sections, frames.xi)
    # 20 per second: the frame count follows the rate, the samples the times
    assert len(pictures.backbone_animation(trace, number, controller, sections,
                                           fps=20).frames.rows) == 11
    assert list(pictures.frame_times(0.0, 10.0)) == pytest.approx(np.arange(101) / 10)
    for bad in (0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="fps"):
            pictures.frame_times(0.0, 1.0, bad)


def test_the_effort_figure_has_a_row_per_actuator_of_every_section(two_sections):
    traces = {c: read_trace(two_sections / f"study1_{c}.csv", 2) for c in ("kinematic", "pdfl")}
    fig = effort_figure(1, traces, sections=2)
    assert len(fig.axes) == 2 * 6
    for i in range(6):
        whole = fig.axes[2 * i + 1]  # the whole run of actuator i + 1
        drawn = {line.get_label(): line.get_ydata() for line in whole.get_lines()}
        for controller, label in (("kinematic", "kinematic"), ("pdfl", "PD+FL")):
            np.testing.assert_array_equal(
                drawn[label], pictures.column(traces[controller], f"controller.tau[{i + 1}]"))
    assert fig.axes[2 * 3].get_ylabel().startswith("s2 tau[1]")
