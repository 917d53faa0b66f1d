"""Ctrl-C, unbounded horizons and memory: the CLI's runs in children that are interrupted
after they started stepping (issue 10, classes 6, 13, 14 and 15). Every child has a timeout:
a hang fails the test."""

from __future__ import annotations

import csv
import json
import os
import signal

import pytest
from host_cases import (
    child_env,
    finish,
    loop_archive,
    read_csv,
    scratch_folders,
    size,
    softarm,
    start,
    vm_kb,
    wait_for,
)

pytestmark = pytest.mark.slow  # long runs in children, interrupted


@pytest.fixture(scope="module")
def study4_ssp(built_fmus, tmp_path_factory):
    return loop_archive(tmp_path_factory.mktemp("loops") / "loop4.ssp", built_fmus, number=4,
                        controller="adaptive_sigma")


def _message_time(line: str) -> float:
    return float(line.split("interrupted at t = ")[1].split(" s")[0])


def test_run_to_1e9_s_starts_at_once_and_ctrl_c_keeps_every_row(study4_ssp, tmp_path):
    """--stop 1e9 (1e12 steps) starts stepping (no list of the points); SIGINT ends it with
    exit 130, the time and the rows, all of them in results.csv, renamed over the previous
    generation's file only then; run.json (written last) says so; TMPDIR is left empty."""
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    out.mkdir()
    tmpdir.mkdir()
    (out / "results.csv").write_text("old generation\n")
    proc = start("run", study4_ssp, "--stop", "1e9", "--out", out,
                 env=child_env(TMPDIR=str(tmpdir)))
    part = out / "results.csv.part"
    wait_for(lambda: size(part) > 100_000, proc, what="rows streamed")
    assert (out / "results.csv").read_text() == "old generation\n"  # atomic: not yet replaced
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    line = err.strip().splitlines()[-1]
    header, rows = read_csv(out / "results.csv")
    t = _message_time(line)
    assert line == f"interrupted at t = {t:.9g} s; {len(rows)} rows kept in {out / 'results.csv'}"
    assert float(rows[-1][0]) == pytest.approx(t, abs=1e-12) and len(rows) == round(t / 1e-3) + 1
    assert len(header) == 43 and all(len(r) == 43 for r in rows)
    manifest = json.loads((out / "run.json").read_text())
    assert (manifest["status"], manifest["rows"], manifest["results"]) == (
        "interrupted", len(rows), "results.csv")
    assert manifest["t_end"] == pytest.approx(t)
    assert not part.exists() and scratch_folders(tmpdir) == []


@pytest.mark.serial  # the master's VmRSS, read while the machine's memory is not shared
def test_memory_stays_flat_while_the_streamed_csv_grows(study4_ssp, tmp_path):
    """VmRSS at two horizons (CSV of 2 MB and of 12 MB, ~0.8 kB a row, ~12000 rows apart):
    kept in memory those rows would take ~17 MB (43 Python floats, ~1.4 kB a row); streamed,
    the master's memory moves < 6 MB."""
    out = tmp_path / "out"
    proc = start("run", study4_ssp, "--stop", "1e9", "--out", out)
    part = out / "results.csv.part"
    samples = []
    for threshold in (2_000_000, 12_000_000):
        wait_for(lambda bytes_=threshold: size(part) > bytes_, proc, timeout=300,
                 what=f"{threshold} bytes streamed")
        samples.append((size(part), vm_kb(proc.pid)))
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    (size0, rss0), (size1, rss1) = samples
    assert size1 - size0 > 9_000_000
    assert abs(rss1 - rss0) < 6 * 1024, samples


def _metrics(path):
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [(int(r["study"]), r["controller"]) for r in csv.DictReader(f)]


def _check_record(out, statuses):
    """runs.json matches the folder: each run's CSV has the rows it records, metrics.csv
    holds exactly the completed runs, no .part file is left."""
    record = json.loads((out / "runs.json").read_text())
    for key, status in statuses.items():
        entry = record["runs"][key]
        assert entry["status"] in status, (key, entry)
        if entry["csv"]:
            header, rows = read_csv(out / entry["csv"])
            assert len(rows) == entry["rows"] and header[-1] == "tip_error"
            assert float(rows[-1][0]) == pytest.approx(entry["t_end"])
    completed = sorted((int(k[5]), k[7:]) for k, e in record["runs"].items()
                       if e["status"] == "completed")
    assert sorted(_metrics(out / "metrics.csv")) == completed
    assert list(out.glob("*.part")) == []
    return record


@pytest.mark.parametrize("how", ["parent", "process-group"])
def test_study_ctrl_c_stops_the_pool_and_records_what_was_computed(how, built_fmus, tmp_path):
    """SIGINT to the parent only, or to the whole process group (a terminal's Ctrl-C):
    exit 130, the message, each started run's rows kept and recorded; never a hang."""
    out, tmpdir = tmp_path / "out", tmp_path / "tmp"
    tmpdir.mkdir()
    proc = start("study", "1", "--out", out, "--fmus", built_fmus, "--jobs", "2",
                 "--stop", "1e4", "--no-report", env=child_env(TMPDIR=str(tmpdir)),
                 new_session=how == "process-group")
    wait_for(lambda: sum(size(p) > 50_000 for p in out.glob("*.part")) == 2, proc,
             what="both workers streaming")
    if how == "parent":
        proc.send_signal(signal.SIGINT)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    assert "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("study 1 interrupted at t = ") and f"; kept in {out}: " in line
    record = _check_record(out, {"study1_kinematic": {"interrupted"},
                                 "study1_pdfl": {"interrupted"},
                                 "study1_passivity": {"not run"}})
    kept = ", ".join(f"{c} (interrupted, {record['runs'][f'study1_{c}']['rows']} rows)"
                     for c in ("kinematic", "pdfl"))
    assert line.endswith(kept)
    assert _metrics(out / "metrics.csv") == []
    assert scratch_folders(tmpdir) == []


def test_interrupted_rerun_never_mixes_generations(built_fmus, tmp_path):
    """A complete run of two controllers, then a re-run of one of them interrupted: its old
    metrics row is gone (its CSV is now the partial one, recorded as interrupted), the other
    run's row and CSV stay, recorded with their own generation."""
    out = tmp_path / "out"
    first = softarm("study", "1", "--controllers", "pdfl,passivity", "--stop", "0.2",
                    "--jobs", "1", "--out", out, "--fmus", built_fmus, "--no-report")
    assert first.returncode == 0, first.stderr
    assert sorted(_metrics(out / "metrics.csv")) == [(1, "passivity"), (1, "pdfl")]
    old = json.loads((out / "runs.json").read_text())
    proc = start("study", "1", "--controllers", "pdfl", "--stop", "1e4", "--jobs", "1",
                 "--out", out, "--fmus", built_fmus, "--no-report")
    wait_for(lambda: size(out / "study1_pdfl.csv.part") > 50_000, proc, what="rows streamed")
    proc.send_signal(signal.SIGINT)
    code, _, err = finish(proc)
    assert code == 130, err
    record = _check_record(out, {"study1_pdfl": {"interrupted"},
                                 "study1_passivity": {"completed"}})
    assert _metrics(out / "metrics.csv") == [(1, "passivity")]
    assert record["runs"]["study1_passivity"] == old["runs"]["study1_passivity"]
    assert record["runs"]["study1_pdfl"]["generation"] == record["generation"] != old[
        "generation"]


def test_study_ctrl_c_during_runs_over_seeds_records_every_seed(built_fmus, tmp_path):
    """Study 4 over three seeds, interrupted while its two single-seed runs stream: they are
    kept and recorded as interrupted, the runs over the seeds as interrupted (seed 1, the
    same runs) or not run, and metrics_seeds.csv holds no row of a run that did not
    complete (none here, so there is no file)."""
    out = tmp_path / "out"
    proc = start("study", "4", "--controllers", "pdfl,passivity", "--seeds", "3", "--stop",
                 "1e4", "--jobs", "2", "--out", out, "--fmus", built_fmus, "--no-report")
    wait_for(lambda: sum(size(p) > 50_000 for p in out.glob("*.part")) == 2, proc,
             what="both workers streaming")
    proc.send_signal(signal.SIGINT)
    code, stdout, err = finish(proc)
    assert code == 130, err
    assert stdout.splitlines()[0] == ("study 4: 2 controllers over the 3 seeds 1-3: 6 runs, "
                                      "2 processes")
    line = err.strip().splitlines()[-1]
    assert line.startswith("study 4 interrupted at t = ") and line.endswith(
        ", over the seeds 0 of 6 runs completed (in metrics_seeds.csv)")
    record = _check_record(out, {"study4_pdfl": {"interrupted"},
                                 "study4_passivity": {"interrupted"}})
    for c in ("pdfl", "passivity"):
        assert record["runs"][f"study4_{c}"]["seed"] == 1
        assert {k: v["status"] for k, v in record["seed_runs"][f"study4_{c}"]["seeds"].items()
                } == {"1": "interrupted", "2": "not run", "3": "not run"}
    assert not (out / "metrics_seeds.csv").exists()
