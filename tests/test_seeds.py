"""Noise seeds as a study setting (issue #22): ``--seed``, ``--seeds``, metrics_seeds.csv, the
spread and the claims over the seeds. Real FMUs through the master, on short runs (2.5 s:
past the 2 s transient, so the steady RMS is defined)."""

import csv
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.studies import scenarios
from cosim.studies.paper import METRIC_COLUMNS, run_one, run_study
from cosim.studies.report import CLAIMS, claim_over_seeds, over_seeds_text, write_report
from cosim.studies.seeds import (
    NOISE_METRICS,
    SEED_COLUMNS,
    SEEDS_FILE,
    SUMMARY_FILE,
    read_seed_metrics,
    seed_list,
    spread_text,
    write_seed_metrics,
)

ROOT = Path(__file__).resolve().parents[1]
CHILD_ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "components")]))
STOP = 2.5  # s
STUDY4 = list(scenarios.STUDIES[4].controllers)
RESULTS = [c for c in METRIC_COLUMNS if c != "wall_s"]  # what a run computes (not its time)


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def study4_seeds(built_fmus, tmp_path_factory):
    """Study 4, every controller at seed 3 and over the seeds 3-5, two processes."""
    out = tmp_path_factory.mktemp("seeds4")
    run_study(4, out, fmu_dir=built_fmus, stop=STOP, jobs=2, verbose=False, seed=3, seeds=3)
    return out


def test_metrics_seeds_has_metrics_columns_and_seed_and_a_row_per_controller_and_seed(
        study4_seeds):
    with open(study4_seeds / SEEDS_FILE, newline="") as f:
        header = next(csv.reader(f))
    assert header == SEED_COLUMNS == ["study", "controller", "seed", *METRIC_COLUMNS[2:]]
    rows = read_rows(study4_seeds / SEEDS_FILE)
    assert [(r["study"], r["controller"], r["seed"]) for r in rows] == [
        ("4", c, str(k)) for c in STUDY4 for k in (3, 4, 5)]
    # the single-seed outputs stay metrics.csv's, at the first seed: the same runs
    single = {r["controller"]: r for r in read_rows(study4_seeds / "metrics.csv")}
    assert list(single) == STUDY4
    for r in rows:
        if r["seed"] == "3":
            assert {k: r[k] for k in METRIC_COLUMNS} == single[r["controller"]]
    record = json.loads((study4_seeds / "runs.json").read_text())
    for c in STUDY4:
        assert record["runs"][f"study4_{c}"]["seed"] == 3
        seeds = record["seed_runs"][f"study4_{c}"]["seeds"]
        assert {k: v["status"] for k, v in seeds.items()} == {
            "3": "completed", "4": "completed", "5": "completed"}
        assert all(v["t_end"] == STOP for v in seeds.values())
    assert sorted(p.name for p in study4_seeds.glob("study4_*.csv")) == sorted(
        f"study4_{c}.csv" for c in STUDY4)  # no run CSV for the other seeds


def test_the_same_seed_gives_bit_identical_metrics(study4_seeds, built_fmus, tmp_path):
    """Seed 4, run alone in this process as the study's single-seed run, gives to the last
    bit the metrics it gave as a run of the seeds in a worker process."""
    run_study(4, tmp_path, controllers=["pdfl_hc", "adaptive_sigma"], fmu_dir=built_fmus,
              stop=STOP, jobs=1, verbose=False, seed=4)
    assert not (tmp_path / SEEDS_FILE).exists()  # one seed: no runs over seeds
    alone = {r["controller"]: r for r in read_rows(tmp_path / "metrics.csv")}
    over = {r["controller"]: r for r in read_rows(study4_seeds / SEEDS_FILE)
            if r["seed"] == "4"}
    for c in ("pdfl_hc", "adaptive_sigma"):
        assert {k: alone[c][k] for k in RESULTS} == {k: over[c][k] for k in RESULTS}
        assert float(alone[c]["rms_steady_m"]) > 0


def test_two_seeds_differ_in_study_4_and_not_in_study_1(study4_seeds, built_fmus):
    rows = read_rows(study4_seeds / SEEDS_FILE)
    for c in STUDY4:
        three, four = ({m: float(r[m]) for m in NOISE_METRICS} for r in rows
                       if r["controller"] == c and r["seed"] in ("3", "4"))
        for m in ("rms_transient_m", "rms_steady_m", "chattering_N"):
            assert three[m] != four[m], (c, m)
    # study 1 has no noise: another seed, the same run to the bit (its whole trace)
    assert not any(scenarios.noise_seeded(scenarios.system(1, c)) for c in
                   scenarios.STUDIES[1].controllers)
    (m3, r3), (m4, r4) = (run_one(1, "pdfl", str(built_fmus), 1e-3, STOP, None, seed=k,
                                  keep_rows=False) for k in (3, 4))
    assert m3.rms_steady_m > 0
    assert {k: getattr(m3, k) for k in RESULTS} == {k: getattr(m4, k) for k in RESULTS}
    assert r3.table(r3.columns).tobytes() == r4.table(r4.columns).tobytes()
    assert scenarios.noise_seeded(scenarios.system(4, "pdfl", seed=3))


def test_a_study_without_noise_runs_once_and_says_the_seed_has_no_effect(built_fmus, tmp_path,
                                                                         capsys):
    run_study(1, tmp_path, controllers=["pdfl"], fmu_dir=built_fmus, stop=0.3, jobs=1,
              seed=7, seeds=4)
    out = capsys.readouterr().out
    assert out.splitlines()[0] == ("study 1: no noise in its loops, so the seed has no effect: "
                                   "each controller runs once (not over 4 seeds)")
    assert not (tmp_path / SEEDS_FILE).exists() and not (tmp_path / SUMMARY_FILE).exists()
    record = json.loads((tmp_path / "runs.json").read_text())
    assert record["runs"]["study1_pdfl"]["seed"] is None and record["seed_runs"] == {}
    write_report(tmp_path)
    assert ("Noise seed: study 1 has no measurement noise, so the seed has no effect on it "
            "(run once whatever `--seeds`).") in (tmp_path / "claims.md").read_text()


def test_summary_is_the_spread_of_the_rows(study4_seeds):
    summary = json.loads((study4_seeds / SUMMARY_FILE).read_text())["study4"]
    assert summary["seeds"] == [3, 4, 5] and list(summary["controllers"]) == STUDY4
    rows = read_rows(study4_seeds / SEEDS_FILE)
    for c in STUDY4:
        for m in NOISE_METRICS:
            x = [float(r[m]) for r in rows if r["controller"] == c]
            st = summary["controllers"][c][m]
            assert st["n"] == 3 and st["min"] == min(x) and st["max"] == max(x)
            assert st["mean"] == pytest.approx(sum(x) / 3, rel=1e-15)
            assert st["sd"] == pytest.approx(statistics.stdev(x), rel=1e-12, abs=0)


def _holds_study4(rows: list[dict], seed: int) -> dict[str, bool]:
    """The study-4 checks at one seed, computed here from the CSV rows (MODEL.md's claim)."""
    m = {r["controller"]: r for r in rows if int(r["seed"]) == seed}
    steady = {c: float(m[c]["rms_steady_m"]) for c in m}
    chatter = {c: float(m[c]["chattering_N"]) for c in m}
    return {"ideal best": min(steady, key=steady.get) == "pdfl_hc",
            "sigma < adaptive": steady["adaptive_sigma"] < steady["adaptive"],
            "sigma < passivity": steady["adaptive_sigma"] < steady["passivity"],
            "PD+FL chatters most": max(chatter, key=chatter.get) == "pdfl"}


def test_claims_report_states_the_seed_and_the_fractions_over_seeds(study4_seeds):
    text = write_report(study4_seeds).read_text()
    assert "Noise seed: study 4 ran with the sensor's noise seed 3 (`--seed`); study 4 also " \
           "ran over the 3 seeds 3-5 (`--seeds`)" in text
    rows = read_rows(study4_seeds / SEEDS_FILE)
    per_seed = [_holds_study4(rows, k) for k in (3, 4, 5)]
    holds = sum(all(c.values()) for c in per_seed)
    verdict = ("**holds over seeds** (on every one)" if holds == 3
               else f"**holds on {holds} of 3 seeds** ({100 * holds / 3:.0f} %)")
    counts = ", ".join(f"{name} {sum(c[name] for c in per_seed)}/3" for name in per_seed[0])
    assert f"Over the 3 seeds 3-5: {verdict}; each check: {counts}\n" in text
    assert text.count("Verdict: **") == 1
    assert "## Spread over noise seeds: study 4" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("| pdfl_hc | rms_steady_m (mm)"))
    x = [1e3 * float(r["rms_steady_m"]) for r in rows if r["controller"] == "pdfl_hc"]
    assert line == (f"| pdfl_hc | rms_steady_m (mm) | {statistics.fmean(x):.4f} | "
                    f"{statistics.stdev(x):.4f} | {min(x):.4f} | {max(x):.4f} |")


def _synthetic(seed: int, pdfl_chatter: float, sigma_steady: float = 5e-3) -> list[dict]:
    """Study-4 rows at one seed: the ideal best, sigma best of the adaptive laws; PD+FL
    chatters most when ``pdfl_chatter`` > 3 N."""
    values = {"pdfl_hc": (1e-4, 0.7), "pdfl": (15e-3, pdfl_chatter),
              "passivity": (11e-3, 2.6), "adaptive": (9e-3, 2.9),
              "adaptive_sigma": (sigma_steady, 3.0)}
    return [{"study": 4, "controller": c, "seed": seed, "rms_transient_m": 0.01,
             "rms_steady_m": steady, "max_abs_tau_N": 300.0, "saturated_fraction": 0.0,
             "chattering_N": chatter, "wall_s": 0.1} for c, (steady, chatter) in values.items()]


def test_fractions_over_seeds_count_the_seeds_where_every_check_holds(tmp_path):
    claim = next(c for c in CLAIMS if c.study == 4)
    write_seed_metrics(tmp_path, _synthetic(1, 9.0) + _synthetic(2, 9.0) + _synthetic(3, 1.0)
                       + _synthetic(4, 9.0, sigma_steady=12e-3))
    over = claim_over_seeds(claim, read_seed_metrics(tmp_path))
    assert over["seeds"] == [1, 2, 3, 4] and over["holds_on"] == [1, 2]
    assert over_seeds_text(over) == (
        "over the 4 seeds 1-4: **holds on 2 of 4 seeds** (50 %); each check: ideal best 4/4, "
        "sigma < adaptive 3/4, sigma < passivity 3/4, PD+FL chatters most 3/4")
    # a seed lacking a controller's run is not counted; all of the rest hold
    write_seed_metrics(tmp_path, [], drop=[(4, c) for c in STUDY4])
    assert not (tmp_path / SEEDS_FILE).exists()  # no row left: no file
    write_seed_metrics(tmp_path, _synthetic(7, 9.0) + _synthetic(8, 9.0)
                       + [r for r in _synthetic(9, 1.0) if r["controller"] != "pdfl"])
    over = claim_over_seeds(claim, read_seed_metrics(tmp_path))
    assert over_seeds_text(over) == (
        "over the 2 seeds 7-8: **holds over seeds** (on every one); each check: ideal best "
        "2/2, sigma < adaptive 2/2, sigma < passivity 2/2, PD+FL chatters most 2/2; not "
        "counted: the seed 9, without every controller's run")
    assert claim_over_seeds(next(c for c in CLAIMS if c.study == 1),
                            read_seed_metrics(tmp_path)) is None  # reads the run CSVs


def test_seed_list_refuses_what_the_sensor_cannot_take():
    assert seed_list(5, 3) == [5, 6, 7] and seed_list(2**31 - 1, 1) == [2**31 - 1]
    for first, count, message in [
            (1, 0, "seeds = 0 must be an integer >= 1"),
            (-1, 2, "seed = -1 must be an integer from 0 to 2147483647"),
            (2**31 - 2, 3, "seeds 2147483646 to 2147483648: 2147483648 is beyond 2147483647, "
                           "the largest seed (the sensor's seed is an FMI Integer)")]:
        with pytest.raises(ValueError) as info:
            seed_list(first, count)
        assert str(info.value) == message


@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_study_4_seeds_prints_the_spread_table(built_fmus, tmp_path):
    """``softarm study 4 --seeds 2``: the spread table on stdout, its numbers those of
    metrics_seeds.csv; the claims report quotes the same."""
    done = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "study", "4", "--seeds", "2", "--stop", str(STOP),
         "--controllers", "pdfl_hc,pdfl", "--out", str(tmp_path), "--fmus", str(built_fmus),
         "--quiet"], capture_output=True, text=True, env=CHILD_ENV, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "study 4: 2 controllers over the 2 seeds 1-2: 4 runs, 2 processes"
    title = lines.index("study 4 over the 2 seeds 1-2: mean, sample standard deviation "
                        "(n - 1), min, max")
    summary = json.loads((tmp_path / SUMMARY_FILE).read_text())["study4"]
    table = spread_text(4, summary).splitlines()
    assert lines[title:title + len(table)] == table and len(table) == 2 + 2 * len(NOISE_METRICS)
    header, *body = (ln.split() for ln in table[1:])
    assert header == ["controller", "metric", "mean", "sd", "min", "max"]
    rows = read_rows(tmp_path / SEEDS_FILE)
    x = [1e3 * float(r["rms_transient_m"]) for r in rows if r["controller"] == "pdfl"]
    assert ["pdfl", "rms_transient_m", "(mm)", f"{statistics.fmean(x):.4f}",
            f"{statistics.stdev(x):.4f}", f"{min(x):.4f}", f"{max(x):.4f}"] in body
    assert not any(ln.startswith("claim of study") for ln in lines)  # needs all controllers
