"""The paper's four studies end to end (10 s each, through the FMUs and the master)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cosim.studies import scenarios
from cosim.studies.paper import METRIC_COLUMNS, run_study
from cosim.studies.report import write_report

pytestmark = pytest.mark.slow  # every study run once for the module

ROOT = Path(__file__).resolve().parents[1]
#: the CLI children run this checkout's code (the editable install may point elsewhere)
CHILD_ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "components")]))


@pytest.fixture(scope="session")
def studies_out(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("studies")
    for number in sorted(scenarios.STUDIES):
        run_study(number, out, fmu_dir=built_fmus, jobs=2, verbose=False)
    write_report(out)
    return out


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_metrics_table_has_the_contracted_columns_and_rows(studies_out):
    with open(studies_out / "metrics.csv", newline="") as f:
        header = next(csv.reader(f))
    assert header == METRIC_COLUMNS
    rows = read_rows(studies_out / "metrics.csv")
    pairs = [(int(r["study"]), r["controller"]) for r in rows]
    expected = [(n, c) for n, s in sorted(scenarios.STUDIES.items()) for c in s.controllers]
    assert sorted(pairs) == sorted(expected)
    assert len(set(pairs)) == len(pairs) == 15


def test_metrics_are_finite_and_sane(studies_out):
    for r in read_rows(studies_out / "metrics.csv"):
        values = {k: float(v) for k, v in r.items() if k != "controller"}
        assert all(np.isfinite(v) for v in values.values()), r
        assert 0 <= values["saturated_fraction"] <= 1
        assert 0 < values["max_abs_tau_N"] <= 500.0 + 1e-9  # the default saturation
        assert 0 < values["rms_steady_m"] < values["rms_transient_m"] < 0.2
        assert values["chattering_N"] > 0 and values["wall_s"] > 0


def test_studies_1_to_3_track_within_a_tenth_of_the_radius(studies_out):
    """Every controller except PD+FL under parametric uncertainty: steady RMS below 10 mm."""
    for r in read_rows(studies_out / "metrics.csv"):
        study, controller = int(r["study"]), r["controller"]
        if study <= 3 and (study, controller) != (2, "pdfl"):
            assert float(r["rms_steady_m"]) < 0.01, (study, controller, r["rms_steady_m"])
    pdfl2 = [r for r in read_rows(studies_out / "metrics.csv")
             if (int(r["study"]), r["controller"]) == (2, "pdfl")][0]
    assert float(pdfl2["rms_steady_m"]) > 0.01  # the uncertainty the paper reports


def test_each_run_csv_holds_every_output_at_every_sample(studies_out):
    with open(studies_out / "study4_adaptive_sigma.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = list(reader)
    assert header[0] == "time" and header[-1] == "tip_error"
    for name in ("plant.tip[3]", "plant.h[2]", "controller.theta_hat[4]", "sensor.y[1]",
                 "observer.qd_hat[3]", "trajectory.tip_d[1]"):
        assert name in header
    assert len(rows) == 10001
    assert float(rows[-1][0]) == 10.0


@pytest.mark.parametrize("number", [1, 2, 3, 4])
def test_figures_are_written(studies_out, number):
    for kind in ("tracking", "path3d", "effort", "error", "backbone"):
        path = studies_out / f"study{number}_{kind}.png"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
    # the animation of the pictured run: 10 s at 10 frames per second, both ends
    pictured = json.loads((studies_out / "runs.json").read_text())["figures"][
        f"study{number}"]["pictured"]
    with Image.open(studies_out / f"study{number}_{pictured}.gif") as gif:
        assert gif.n_frames == 101


def test_claims_report_gives_a_verdict_per_study(studies_out):
    text = (studies_out / "claims.md").read_text()
    assert text.count("Verdict: **") == 4
    for number in (1, 2, 3, 4):
        assert f"## Study {number}" in text


def test_study_cli_rejects_unknown_studies_and_controllers(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "study", "5", "--out",
                          str(tmp_path)], capture_output=True, text=True,
                         env=CHILD_ENV)
    assert bad.returncode == 2 and "study 5 does not exist" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "study", "1", "--controllers",
                          "pdfl,foo", "--out", str(tmp_path)], capture_output=True, text=True,
                         env=CHILD_ENV)
    assert bad.returncode == 2 and "study 1 has no controller 'foo'" in bad.stderr
