"""Robustness campaigns (issue #14) on a real LocalCluster with 2 worker processes and the
real FMUs, short horizons: rows, columns and statuses; reproducibility across worker counts;
a worker killed mid-campaign and a campaign killed and resumed, each losing nothing; a Sobol
design on the Ishigami function (a tiny test FMU) recovering its known indices."""

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from scipy import stats

from cosim.campaign import design, summary
from cosim.campaign.driver import check_parameters, run_campaign, tasks
from cosim.campaign.report import claim_sections
from cosim.campaign.runner import (
    STUDY_METRICS,
    TIMING_METRICS,
    Loop,
    final_values,
    study_loop,
)
from cosim.campaign.spec import CampaignSpec, Parameter, SpecError, load_spec, parse_spec
from cosim.cli import main
from cosim.runtime.build import build_all
from cosim.runtime.system import ComponentSpec, SystemSpec

pytestmark = pytest.mark.slow  # local Dask clusters and real campaigns

ROOT = Path(__file__).resolve().parents[1]

# Statuses of every kind at a 0.3 s horizon, each run as cheap as a normal one: a circle
# centred below the base is refused by the trajectory (failed; a negative m or K is refused
# earlier, by the spec check against their declared min); a circle centred more than ~1.4 m
# above the base (the arm is 0.15 m long) leaves a tracking RMS past the 1 m divergence bound
# (diverged); the rest is ok.
STATUS_SPEC = """
study = 2
controllers = ["pdfl", "passivity", "adaptive"]
stop = 0.3
samples = 10
design = "monte-carlo"
seed = 3
[parameters]
"plant.m" = { dist = "uniform", low = 0.06, high = 0.2 }
"trajectory.centre[3]" = { dist = "uniform", low = -0.4, high = 3.0 }
"plant.K[2]" = { dist = "uniform", low = 1500.0, high = 1900.0 }
"controller.tau_max" = { value = 600.0 }
"""
FACTORS = ["plant.m", "trajectory.centre[3]", "plant.K[2]"]
FACTORS_X = ["f.x1", "f.x2", "f.x3"]  # the Ishigami function's
COMPARED = [m for m in STUDY_METRICS if m not in TIMING_METRICS]


def write_spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def campaign_cli(*args):
    """``softarm campaign`` in a subprocess (the worktree's code), its CompletedProcess."""
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'components'}")
    return subprocess.run([sys.executable, "-m", "cosim.cli", "campaign", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=300)


@contextlib.contextmanager
def local_cluster(folder):
    """A LocalCluster of 2 worker processes and its client, every file of Dask's (the
    scheduler's workspace too) in ``folder``, and the workers' TMPDIR too: a worker that is
    killed (by a test, or by Dask when it is slow to close) cannot remove the FMUs it
    extracted, which must not count against the run's TMPDIR (suspected cause of 10
    ``softarm_fmu_*`` folders left twice in full runs on a slow machine)."""
    import dask
    from distributed import Client, LocalCluster

    worker_tmp = Path(folder) / "tmp"
    worker_tmp.mkdir(parents=True, exist_ok=True)
    saved = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(worker_tmp)  # read by the spawned workers, also a restarted one
    try:
        with dask.config.set({"temporary-directory": str(folder)}), \
                LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                             dashboard_address=":0", local_directory=str(folder)) as cluster, \
                Client(cluster) as client:
            yield cluster, client
    finally:
        if saved is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved


def rows(out):
    return pq.read_table(Path(out) / "runs.parquet").to_pandas()


def assert_same_rows(a, b):
    """Same run_ids in the same order, bit-identical drawn values, statuses and metrics."""
    assert a["run_id"].tolist() == b["run_id"].tolist()
    for column in ["draw", "controller", "status", *FACTORS]:
        assert a[column].tolist() == b[column].tolist(), column
    for m in COMPARED:
        np.testing.assert_array_equal(a[m].to_numpy(), b[m].to_numpy(), err_msg=m)


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    return write_spec(tmp_path_factory.mktemp("spec"), STATUS_SPEC)


@pytest.fixture(scope="module")
def two_workers(built_fmus, spec_file, tmp_path_factory):
    """The status campaign through ``softarm campaign`` with 2 workers (in process)."""
    out = tmp_path_factory.mktemp("two_workers")
    code = main(["campaign", str(spec_file), "--out", str(out), "--workers", "2",
                 "--fmus", str(built_fmus)])
    assert code == 0
    return out


# -- the spec, checked before anything runs --------------------------------------------------
@pytest.mark.parametrize("entry, message", [
    ('"plant.KK[1]" = { dist = "uniform", low = 1.0, high = 2.0 }',
     "parameter 'plant.KK[1]': the FMU SoftArmPlant (instance 'plant', controller 'pdfl') "
     "has no variable 'KK[1]'"),
    ('"sensor.seed" = { dist = "integers", low = 0, high = 10 }',
     "parameter 'sensor.seed': the loop of study 2 (controller 'pdfl') has no instance "
     "'sensor'; its instances: trajectory, controller, plant"),
    ('"controller.Kp[1]" = { dist = "uniform", low = 1.0, high = 2.0 }',
     "parameter 'controller.Kp[1]': the FMU PassivityController (instance 'controller', "
     "controller 'passivity') has no variable 'Kp[1]'"),
    ('"plant.q[1]" = { dist = "uniform", low = 0.0, high = 0.01 }',
     "parameter 'plant.q[1]': SoftArmPlant.q[1] is an output, not a parameter"),
    ('"plant.m" = { dist = "gamma", a = 1.0 }',
     "parameters.'plant.m'.dist = 'gamma' must be one of uniform, normal, truncnormal, "
     "lognormal, integers"),
    ('"plant.m" = { dist = "lognormal", mean = 1.0, std = 2.0 }',
     "parameters.'plant.m' (lognormal) needs exactly the keys mu, sigma; unknown ['mean', "
     "'std']; missing ['mu', 'sigma']"),
    ('"plant.m" = { dist = "lognormal", mu = -2.0, sigma = 0.0 }',
     "parameters.'plant.m'.sigma = 0.0 must be > 0"),
    ('"plant.m" = { dist = "truncnormal", mean = 0.13, std = 0.05, low = 0.2, high = 0.1 }',
     "parameters.'plant.m'.high = 0.1 must be > low = 0.2"),
    ('"plant.m" = { dist = "truncnormal", mean = 0.13, std = 0.05, low = 0.1 }',
     "parameters.'plant.m' (truncnormal) needs exactly the keys mean, std, low, high; "
     "missing ['high']"),
    ('"plant.m" = { dist = "uniform", low = 0.2, high = 0.1 }',
     "parameters.'plant.m'.high = 0.1 must be > low = 0.2"),
    ('"plant.hysteresis" = { dist = "uniform", low = 0.0, high = 1.0 }',
     "SoftArmPlant.hysteresis is Boolean: give { value = true } or { value = false }"),
    ('"plant.m" = { value = true }\n"plant.g" = { dist = "uniform", low = 9.0, high = 10.0 }',
     "parameter 'plant.m': SoftArmPlant.m is Real, not Boolean: value = true must be a number"),
    # the ranges the FMUs declare (softarm.bounds): m > 0, K >= 0; refused when a draw falls
    # outside with a probability above 1e-9: 0.04 / 0.24 here, Phi(-0.13 / 0.05) = 0.00466
    ('"plant.m" = { dist = "uniform", low = -0.04, high = 0.2 }',
     "parameter 'plant.m': a draw of uniform(low=-0.04, high=0.2) falls outside "
     "SoftArmPlant.m's declared range [4.94066e-324, inf] with probability 0.167, above the "
     "1e-09 a campaign accepts"),
    ('"plant.m" = { dist = "normal", mean = 0.13, std = 0.05 }',
     "parameter 'plant.m': a draw of normal(mean=0.13, std=0.05) falls outside "
     "SoftArmPlant.m's declared range [4.94066e-324, inf] with probability 0.00466, above the "
     "1e-09 a campaign accepts"),
    ('"plant.K" = { dist = "truncnormal", mean = 1700.0, std = 300.0, low = -10.0, '
     'high = 2400.0 }',
     "parameter 'plant.K': a draw of truncnormal(mean=1700, std=300, low=-10, high=2400) falls "
     "outside SoftArmPlant.K[1]'s declared range [0, inf] with probability 1.3e-09, above the "
     "1e-09 a campaign accepts"),
    ('"plant.m" = { value = -0.1 }\n"plant.g" = { dist = "uniform", low = 9.0, high = 10.0 }',
     "parameter 'plant.m': value = -0.1 is outside SoftArmPlant.m's declared range "
     "[4.94066e-324, inf]"),
])
def test_a_bad_parameter_is_one_line_exit_2_before_anything_runs(built_fmus, tmp_path,
                                                                  capsys, entry, message):
    spec = write_spec(tmp_path, "\n".join([
        "study = 2", 'controllers = ["pdfl", "passivity"]', "samples = 2",
        'design = "monte-carlo"', "seed = 1", "[parameters]", entry]))
    out = tmp_path / "out"
    code = main(["campaign", str(spec), "--out", str(out), "--fmus", str(built_fmus)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: {spec}: ") and err.count("\n") == 1, err
    assert message in err
    assert not out.exists()  # nothing ran, nothing written


@pytest.mark.parametrize("text, message", [
    ('study = 5\ncontrollers = ["pdfl"]', "study 5 does not exist"),
    ('study = 2\ncontrollers = ["kinematic"]', "study 2 has no controller 'kinematic': "
     "choose one of pdfl, passivity, adaptive"),
    ('study = 2\ncontrollers = ["pdfl"]\nsamples = 0', "samples = 0 must be a finite number > 0"),
    ('study = 2\ncontrollers = ["pdfl"]\ndesign = "grid"', "design = 'grid' must be one of"),
    ('study = 2\ncontrollers = ["pdfl"]\nsamplez = 3', "unknown key(s) samplez"),
])
def test_top_level_keys_are_checked(tmp_path, text, message):
    base = {"samples": "samples = 2", "design": 'design = "sobol"', "seed": "seed = 1"}
    lines = [text] + [v for k, v in base.items() if f"{k} =" not in text]
    lines += ["[parameters]", '"plant.m" = { dist = "uniform", low = 0.1, high = 0.2 }',
              '"plant.g" = { dist = "uniform", low = 9.0, high = 10.0 }']
    with pytest.raises(SpecError, match="^" + re.escape(str(tmp_path))) as info:
        load_spec(write_spec(tmp_path, "\n".join(lines)))
    assert message in str(info.value)


def test_an_integer_parameter_takes_integers_only(built_fmus, tmp_path):
    spec = load_spec(write_spec(tmp_path, "\n".join([
        "study = 4", 'controllers = ["pdfl"]', "samples = 2", 'design = "monte-carlo"',
        "seed = 1", "[parameters]",
        '"sensor.seed" = { dist = "uniform", low = 0.0, high = 10.0 }'])))
    with pytest.raises(SpecError, match="Sensor.seed is an Integer: use dist = \"integers\", "
                                        "not 'uniform'"):
        check_parameters(spec, study_loop(4, spec.controllers), built_fmus)


def test_an_integer_parameter_stays_within_the_fmi_integer(built_fmus, tmp_path):
    """sensor.seed beyond 2**31 - 1 is refused before anything runs (the FMU declares no
    maximum; ctypes would wrap the value into another seed)."""
    spec = load_spec(write_spec(tmp_path, "\n".join([
        "study = 4", 'controllers = ["pdfl"]', "samples = 2", 'design = "monte-carlo"',
        "seed = 1", "[parameters]",
        '"sensor.seed" = { dist = "integers", low = 0, high = 4294967296 }'])))
    with pytest.raises(SpecError) as info:
        check_parameters(spec, study_loop(4, spec.controllers), built_fmus)
    assert str(info.value).endswith(
        "parameter 'sensor.seed': values in [0, 4294967295] fall outside the range of an FMI "
        "Integer (-2147483648 to 2147483647), Sensor.seed's type")
    fixed = load_spec(write_spec(tmp_path, "\n".join([
        "study = 4", 'controllers = ["pdfl"]', "samples = 2", 'design = "monte-carlo"',
        "seed = 1", "[parameters]", '"sensor.seed" = { value = 7 }',
        '"plant.m" = { dist = "uniform", low = 0.1, high = 0.2 }'])))
    check_parameters(fixed, study_loop(4, fixed.controllers), built_fmus)  # a fixed seed


def test_draws_depend_on_spec_and_seed_only_with_common_random_numbers():
    data = {"study": 4, "controllers": ["pdfl", "passivity"], "samples": 16,
            "design": "latin-hypercube", "seed": 7,
            "parameters": {"plant.K": {"dist": "uniform", "low": 1020.0, "high": 2380.0},
                           "sensor.seed": {"dist": "integers", "low": 0, "high": 1000}}}
    spec = parse_spec(data)
    first, again = tasks(spec), tasks(parse_spec(data))
    assert first == again
    assert tasks(parse_spec(data | {"seed": 8})) != first
    for pdfl, passivity in zip(first[::2], first[1::2]):  # draw-major, one plant per draw
        assert pdfl.draw == passivity.draw and pdfl.values == passivity.values
    seeds = [t.values["sensor.seed"] for t in first]
    assert all(type(s) is int and 0 <= s < 1000 for s in seeds)
    # a Latin hypercube puts exactly one draw in each of the 16 strata of every factor
    k = np.array([t.values["plant.K"] for t in first[::2]])
    assert sorted(np.floor((k - 1020.0) / (1360.0 / 16)).astype(int)) == list(range(16))
    sobol = parse_spec(data | {"design": "sobol", "samples": 8})
    assert len(design.draws(sobol)) == 8 * (2 + 2)  # Saltelli, first and total order


# -- a campaign on the real loop ---------------------------------------------------------
def test_rows_columns_and_statuses(two_workers):
    runs = rows(two_workers)
    expected_ids = [f"{d:06d}-{c}" for d in range(10) for c in ("pdfl", "passivity", "adaptive")]
    assert runs["run_id"].tolist() == expected_ids
    assert list(runs.columns) == ["run_id", "draw", "controller", "status", "error", *FACTORS,
                                  *STUDY_METRICS, "worker"]
    assert set(runs["status"]) == {"ok", "failed", "diverged"}
    for r in runs.to_dict("records"):
        z, status, error = r["trajectory.centre[3]"], r["status"], r["error"]
        if z < 0:
            assert status == "failed"
            # the master's first read of the outputs, in initialization mode, names it
            assert "returned fmi2Error from fmi2GetReal at t = 0 s: fmi2GetReal:" in error
            assert f"invalid parameters: tip z = {z!r} m must be > 0" in error
        elif status == "ok":
            assert pd.isna(error)
            assert 0 < r["rms_transient_m"] <= 1.0 and r["max_abs_tau_N"] > 0
            assert math.isnan(r["rms_steady_m"])  # no sample of the 2-10 s window in 0.3 s
        else:
            assert status == "diverged" and r["trajectory.centre[3]"] > 1.0
            assert error.startswith("beyond the divergence bound: rms_transient_m = ")
            assert r["rms_transient_m"] > 1.0
    assert runs["worker"].str.startswith("tcp://").all() and runs["worker"].nunique() == 2
    # every controller saw the same plant in each draw
    assert (runs.groupby("draw")[FACTORS].nunique() == 1).all().all()


def test_outputs_summary_report_and_figures(two_workers):
    table = pd.read_csv(two_workers / "summary.csv")
    runs = rows(two_workers)
    assert table["controller"].tolist() == ["pdfl", "passivity", "adaptive"]
    for c in table.itertuples():
        mine = runs[runs["controller"] == c.controller]
        assert c.n == 10 and c.n_failed == (mine["status"] != "ok").sum()
        assert c.n_diverged == (mine["status"] == "diverged").sum()
        ok = mine.loc[mine["status"] == "ok", "max_abs_tau_N"]
        if len(ok):
            assert c.max_abs_tau_N_q50 == pytest.approx(np.quantile(ok, 0.5))
    for other in ("passivity", "adaptive"):
        assert {f"p_beats_{other}", f"p_beats_{other}_low", f"p_beats_{other}_high"} <= set(
            table.columns)
    for name in ("distributions.png", "rms_steady_vs_parameters.png"):
        assert (two_workers / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (two_workers / "report.md").read_text()
    assert "## Study 2 (parametric uncertainty)" in report
    assert "Not checked: this campaign runs study 2's loop" in report
    assert "runs stop at 0.3 s, not the paper's 10 s" in report
    assert not (two_workers / "sobol.csv").exists()  # monte-carlo design
    assert "dashboard: http://" in (two_workers / "campaign.log").read_text()


def test_bit_identical_with_one_worker_and_no_fmu_folders_left(two_workers, built_fmus,
                                                               spec_file, tmp_path):
    spec = load_spec(spec_file)
    scratch = tmp_path / "scratch"
    outcome = run_campaign(spec, study_loop(2, spec.controllers, spec.step, spec.stop),
                           built_fmus, tmp_path / "one", workers=1,
                           local_directory=str(scratch))
    one = outcome.store.rows().to_pandas()
    assert one["worker"].nunique() == 1
    assert_same_rows(one, rows(two_workers))
    assert not list(scratch.rglob("softarm-fmus*/*"))  # the workers removed their copies


def test_a_worker_killed_mid_campaign_loses_and_duplicates_nothing(two_workers, built_fmus,
                                                                   spec_file, tmp_path):
    spec = load_spec(spec_file)
    out = tmp_path / "killed"
    with local_cluster(tmp_path / "scratch") as (cluster, client):
        outcome = {}

        def campaign():
            outcome["value"] = run_campaign(
                spec, study_loop(2, spec.controllers, spec.step, spec.stop), built_fmus, out,
                scheduler=cluster.scheduler_address)

        thread = threading.Thread(target=campaign)
        thread.start()
        deadline = time.monotonic() + 120
        while len(list((out / "runs.parts").glob("*.parquet"))) < 3:
            assert time.monotonic() < deadline and thread.is_alive()
            time.sleep(0.02)
        before = client.run(os.getpid)
        victim = next(iter(before.values()))
        os.kill(victim, signal.SIGKILL)
        finished_at_kill = len(list((out / "runs.parts").glob("*.parquet")))
        thread.join(timeout=180)
        assert not thread.is_alive()
        client.wait_for_workers(2, timeout=60)
        after = client.run(os.getpid)
    assert finished_at_kill < 30
    assert victim not in after.values() and len(after) == 2  # the nanny replaced it
    runs = outcome["value"].store.rows().to_pandas()
    assert_same_rows(runs, rows(two_workers))  # every row once, the rerun one identical
    log = (out / "campaign.log").read_text()
    assert "campaign: 30/30 runs" in log  # each task stored once


def test_a_killed_campaign_resumes_to_the_same_rows(two_workers, built_fmus, spec_file,
                                                    tmp_path):
    out = tmp_path / "resumed"
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'components'}",
               TMPDIR=str(tmp_path))  # the killed workers' scratch folders stay in tmp_path
    process = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "campaign", str(spec_file), "--out", str(out),
         "--workers", "2", "--fmus", str(built_fmus)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "runs.parts").glob("*.parquet"))) < 5:
            assert time.monotonic() < deadline and process.poll() is None
            time.sleep(0.02)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the campaign and its worker processes
        process.wait()
    kept = len(list((out / "runs.parts").glob("*.parquet")))
    assert 5 <= kept < 30 and not (out / "runs.parquet").exists()
    again = campaign_cli(spec_file, "--out", out, "--fmus", built_fmus, "--workers", "2")
    assert again.returncode == 2
    assert "already holds campaign results: add --resume" in again.stderr
    resumed = campaign_cli(spec_file, "--out", out, "--fmus", built_fmus, "--workers", "2",
                           "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{30 - kept} run now" in resumed.stdout and f"{kept} resumed" in resumed.stdout
    assert_same_rows(rows(out), rows(two_workers))


def test_resume_refuses_a_changed_spec(two_workers, built_fmus, tmp_path, capsys):
    changed = write_spec(tmp_path, STATUS_SPEC.replace("seed = 3", "seed = 4"))
    code = main(["campaign", str(changed), "--out", str(two_workers), "--resume",
                 "--fmus", str(built_fmus)])
    assert code == 2
    assert "--resume with a spec that differs from the one" in capsys.readouterr().err


# -- Sobol indices of a function with known indices ------------------------------------------
def ishigami_indices(a=7.0, b=0.1):
    """Exact S1 and ST of y = sin x1 + a sin^2 x2 + b x3^4 sin x1, x_i ~ U(-pi, pi)."""
    pi = math.pi
    v1 = 0.5 * (1 + b * pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return {"f.x1": (v1 / v, (v1 + v13) / v), "f.x2": (v2 / v, v2 / v),
            "f.x3": (0.0, v13 / v)}


@pytest.fixture(scope="module")
def ishigami_fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("ishigami_fmu")
    build_all(out, script_dir=ROOT / "tests" / "campaign_fmus", verbose=False)
    return out


def ishigami(samples=256, low=-math.pi):
    spec = CampaignSpec(0, ("ishigami",), samples, "sobol", 1, tuple(
        Parameter(f"f.x{i}", "uniform", (low, math.pi)) for i in (1, 2, 3)),
        stop=1.0, step=1.0, source="ishigami")
    system = SystemSpec("ishigami", [ComponentSpec("f", "Ishigami")], [], stop_time=1.0,
                        step=1.0)
    loop = Loop("the Ishigami function", {"ishigami": system}, ("f.y",),
                partial(final_values, ("f.y",)), stop=1.0)
    return spec, loop


def test_declared_min_max_are_checked(ishigami_fmus):
    spec, loop = ishigami(low=-4.0)
    with pytest.raises(SpecError) as info:
        check_parameters(spec, loop, ishigami_fmus)
    assert str(info.value) == ("ishigami: parameter 'f.x1': a draw of uniform(low=-4, "
                               "high=3.14159) falls outside Ishigami.x1's declared range "
                               "[-3.14159, 3.14159] with probability 0.12, above the 1e-09 a "
                               "campaign accepts")


# -- distributions and declared ranges (issue 21.7) -----------------------------------------
def study2_spec(parameters, **top):
    return parse_spec({"study": 2, "controllers": ["pdfl", "passivity"], "samples": 2,
                       "design": "monte-carlo", "seed": 1, "parameters": parameters} | top,
                      "spec.toml")


def test_the_textbook_uncertainty_model_is_accepted(built_fmus):
    """normal(0.13, 0.01) for m > 0 (6e-39 outside) and normal(1700, 100) for K >= 0 (1e-65),
    a lognormal D (always > 0), a truncnormal cut inside K's range: all accepted."""
    spec = study2_spec({
        "plant.m": {"dist": "normal", "mean": 0.13, "std": 0.01},
        "plant.K[1]": {"dist": "normal", "mean": 1700.0, "std": 100.0},
        "plant.D": {"dist": "lognormal", "mu": math.log(110.0), "sigma": 0.2},
        "plant.K[2]": {"dist": "truncnormal", "mean": 1700.0, "std": 600.0, "low": 0.0,
                       "high": 3000.0}})
    targets = check_parameters(spec, study_loop(2, spec.controllers), built_fmus)
    assert targets == {"plant.m": ("plant", ("m",)), "plant.K[1]": ("plant", ("K[1]",)),
                       "plant.D": ("plant", ("D[1]", "D[2]", "D[3]")),
                       "plant.K[2]": ("plant", ("K[2]",))}


@pytest.mark.parametrize("z, accepted", [(6.2, True), (6.0, False)])
def test_the_threshold_is_1e_9_outside_the_declared_range(ishigami_fmus, z, accepted):
    """x1 in [-pi, pi] drawn from normal(0, pi / z): 2 Phi(-z) outside, 5.6e-10 for z = 6.2
    (accepted), 1.97e-9 for z = 6 (refused, the probability in the message)."""
    spec, loop = ishigami()
    spec = replace(spec, parameters=(Parameter("f.x1", "normal", (0.0, math.pi / z)),
                                     *spec.parameters[1:]))
    if accepted:
        assert check_parameters(spec, loop, ishigami_fmus)["f.x1"] == ("f", ("x1",))
        return
    with pytest.raises(SpecError) as info:
        check_parameters(spec, loop, ishigami_fmus)
    assert str(info.value) == ("ishigami: parameter 'f.x1': a draw of normal(mean=0, "
                               "std=0.523599) falls outside Ishigami.x1's declared range "
                               "[-3.14159, 3.14159] with probability 1.97e-09, above the 1e-09 "
                               "a campaign accepts")


DISTRIBUTION_CASES = {
    "uniform": ({"dist": "uniform", "low": 0.05, "high": 0.2}, stats.uniform(0.05, 0.15)),
    "normal": ({"dist": "normal", "mean": 0.13, "std": 0.01}, stats.norm(0.13, 0.01)),
    "truncnormal": ({"dist": "truncnormal", "mean": 0.13, "std": 0.05, "low": 0.1,
                     "high": 0.3}, stats.truncnorm(-0.6, 3.4, loc=0.13, scale=0.05)),
    "lognormal": ({"dist": "lognormal", "mu": math.log(110.0), "sigma": 0.25},
                  stats.lognorm(s=0.25, scale=110.0)),
}


@pytest.mark.parametrize("design_name", ["monte-carlo", "latin-hypercube"])
@pytest.mark.parametrize("case", list(DISTRIBUTION_CASES))
def test_draws_follow_scipys_distributions(case, design_name):
    """The inverse-CDF map is scipy.stats' ppf (to 1e-12), and 4000 draws (seed 5) pass a KS
    test against it and match its mean and standard deviation; a truncnormal stays in
    [low, high]."""
    entry, reference = DISTRIBUTION_CASES[case]
    spec = study2_spec({"plant.x": entry}, samples=4000, seed=5, design=design_name)
    u = np.linspace(0.0005, 0.9995, 1999)
    np.testing.assert_allclose(design.transform(spec.factors[0], u), reference.ppf(u),
                               rtol=1e-12)
    values = np.array([d["plant.x"] for d in design.draws(spec)])
    assert stats.kstest(values, reference.cdf).pvalue > 0.05
    se = reference.std() / math.sqrt(len(values))
    assert abs(values.mean() - reference.mean()) < 4 * se
    assert values.std() == pytest.approx(reference.std(), rel=0.05)
    if case == "truncnormal":
        assert 0.1 <= values.min() and values.max() <= 0.3


def test_the_issues_normal_mass_runs_through_softarm_campaign(built_fmus, tmp_path, capsys):
    """The spec of issue 21.7 (m ~ normal(0.13, 0.01)), once refused, runs: exit 0, every
    run ok with the drawn m."""
    spec = write_spec(tmp_path, "\n".join([
        "study = 2", 'controllers = ["pdfl"]', "stop = 0.2", "samples = 2",
        'design = "monte-carlo"', "seed = 1", "[parameters]",
        '"plant.m" = { dist = "normal", mean = 0.13, std = 0.01 }']))
    out = tmp_path / "out"
    code = main(["campaign", str(spec), "--out", str(out), "--workers", "1",
                 "--fmus", str(built_fmus), "--quiet"])
    assert code == 0, capsys.readouterr().err
    runs = rows(out)
    assert runs["status"].tolist() == ["ok", "ok"]
    assert runs["plant.m"].tolist() == [d["plant.m"] for d in design.draws(load_spec(spec))]


def test_a_draw_outside_the_declared_range_is_a_failed_run_not_a_crash(ishigami_fmus,
                                                                       tmp_path):
    """On a local Dask cluster: a campaign with x1 ~ normal(0, pi / 6.2) finishes, every run
    ok and evaluated by the FMU. A draw outside [-pi, pi] has probability 5.6e-10 per run, so
    one is made by hand and sent down the same path (the driver's submission, the workers'
    FMUs, the store): its row is a failed run with the reason, not simulated (the Ishigami FMU
    would compute it), and the run beside it is ok."""
    from cosim.campaign.driver import ProgressLog, _checked, _submit
    from cosim.campaign.runner import Task, fmu_blobs
    from cosim.campaign.store import Store, schema

    spec, loop = ishigami(samples=8)
    spec = replace(spec, design="monte-carlo", parameters=(
        Parameter("f.x1", "normal", (0.0, math.pi / 6.2)), *spec.parameters[1:]))
    with local_cluster(tmp_path / "scratch") as (cluster, client):
        outcome = run_campaign(spec, loop, ishigami_fmus, tmp_path / "normal",
                               scheduler=cluster.scheduler_address, quiet=True)
        runs = outcome.store.rows().to_pandas()
        assert len(runs) == 8 and (runs["status"] == "ok").all()
        x = runs[["f.x1", "f.x2", "f.x3"]].to_numpy()
        np.testing.assert_allclose(runs["f.y"], np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2
                                   + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0]), rtol=1e-12)

        targets, limits = _checked(spec, loop, ishigami_fmus)
        store = Store(tmp_path / "by_hand", schema([(n, False) for n in FACTORS_X], ["f.y"]),
                      ["ishigami"])
        by_hand = [Task("000000-ishigami", 0, "ishigami", {"f.x1": 4.0, "f.x2": 0.5,
                                                            "f.x3": 0.5}),
                   Task("000001-ishigami", 1, "ishigami", {"f.x1": 3.0, "f.x2": 0.5,
                                                            "f.x3": 0.5})]
        (tmp_path / "by_hand").mkdir()
        _submit(client, by_hand, spec, loop, targets, fmu_blobs(loop, ishigami_fmus), store,
                ProgressLog(tmp_path / "by_hand" / "campaign.log", 2, None), False, limits)
    outside, inside = store.rows().to_pylist()
    assert (outside["status"], outside["error"]) == (
        "failed", "f.x1 = 4.0 is outside Ishigami.x1's declared range [-3.14159, 3.14159]: "
                  "not run")
    assert math.isnan(outside["f.y"]) and outside["worker"].startswith("tcp://")
    assert inside["status"] == "ok" and inside["f.y"] == pytest.approx(
        math.sin(3.0) + 7 * math.sin(0.5) ** 2 + 0.1 * 0.5**4 * math.sin(3.0), rel=1e-12)


def test_sobol_recovers_the_ishigami_indices(ishigami_fmus, tmp_path):
    spec, loop = ishigami()
    outcome = run_campaign(spec, loop, ishigami_fmus, tmp_path, workers=2,
                           local_directory=str(tmp_path / "scratch"))
    runs = outcome.store.rows().to_pandas()
    assert len(runs) == 256 * 5 and (runs["status"] == "ok").all()
    x = runs[["f.x1", "f.x2", "f.x3"]].to_numpy()
    exact = np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])
    np.testing.assert_allclose(runs["f.y"], exact, rtol=1e-12, atol=1e-12)  # the FMU ran
    table = summary.sobol(runs, spec, metric="f.y").set_index("parameter")
    for name, (s1, st) in ishigami_indices().items():
        row = table.loc[name]
        assert abs(row.S1 - s1) <= row.S1_conf, (name, row.S1, s1, row.S1_conf)
        assert abs(row.ST - st) <= row.ST_conf, (name, row.ST, st, row.ST_conf)
        assert row.S1_conf < 0.2 and row.ST_conf < 0.2  # informative intervals


# -- the statistics of summary.csv and report.md ---------------------------------------------
def paired_runs(adaptive, passivity, pdfl):
    out = []
    for draw, values in enumerate(zip(adaptive, passivity, pdfl)):
        for c, v in zip(("adaptive", "passivity", "pdfl"), values):
            out.append({"draw": draw, "controller": c,
                        "status": "ok" if np.isfinite(v) else "failed", "rms_steady_m": v,
                        "chattering_N": 1.0})
    return pd.DataFrame(out)


def test_wilson_interval_and_paired_comparison():
    p, low, high = summary.wilson(9, 10)
    centre = (0.9 + 1.96**2 / 20) / (1 + 1.96**2 / 10)
    assert p == 0.9 and (low + high) / 2 == pytest.approx(centre, rel=1e-3)
    assert low == pytest.approx(0.5958, abs=1e-4) and high == pytest.approx(0.9821, abs=1e-4)
    nan = math.nan
    runs = paired_runs([1, 1, 3, nan, nan], [2, 2, 2, 1, nan], [3, 3, 1, 2, 2])
    assert summary.beats(runs, "adaptive", "passivity") == (2, 4)  # a failed run loses
    assert summary.beats(runs, "passivity", "adaptive") == (2, 4)  # the last draw left out
    assert summary.all_best(runs, ["adaptive", "passivity", "pdfl"]) == (2, 3)


def test_report_states_the_fraction_of_plants_with_its_interval():
    spec = parse_spec({"study": 2, "controllers": ["pdfl", "passivity", "adaptive"],
                       "samples": 10, "design": "monte-carlo", "seed": 1,
                       "parameters": {"plant.m": {"dist": "uniform", "low": 0.1,
                                                  "high": 0.2}}})
    runs = paired_runs([1] * 9 + [3], [2] * 10, [3] * 9 + [1])
    text = "\n".join(claim_sections(runs, spec))
    assert ("adaptive passivity beats passivity on rms_steady_m in 90.0 % [59.6, 98.2] of "
            "plants: holds") in text
    assert "the full ranking adaptive passivity < passivity < PD+FL holds in 90.0 %" in text
    assert "Verdict over the campaign: **holds**" in text


def test_sobol_outputs_of_a_study_campaign(built_fmus, tmp_path):
    """sobol.csv, its figure and the report's Sobol section on the real loop (tiny design)."""
    spec = write_spec(tmp_path, "\n".join([
        "study = 2", 'controllers = ["adaptive"]', "stop = 2.01", "samples = 2",
        'design = "sobol"', "seed = 1", "[parameters]",
        '"plant.K" = { dist = "uniform", low = 1020.0, high = 2380.0 }',
        '"plant.m" = { dist = "uniform", low = 0.078, high = 0.182 }']))
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2",
                 "--fmus", str(built_fmus)]) == 0
    runs = rows(out)
    assert len(runs) == 2 * (2 + 2) and (runs["status"] == "ok").all()
    assert np.isfinite(runs["rms_steady_m"]).all()  # 11 samples of the steady window
    table = pd.read_csv(out / "sobol.csv")
    assert list(table.columns) == ["controller", "parameter", "S1", "S1_conf", "ST", "ST_conf"]
    assert table["parameter"].tolist() == ["plant.K", "plant.m"]
    assert np.isfinite(table[["S1", "ST"]].to_numpy()).all()
    assert (out / "sobol.png").read_bytes()[:4] == b"\x89PNG"
    assert "## Sobol indices of rms_steady_m (sobol.csv)" in (out / "report.md").read_text()


def test_a_quiet_campaign_keeps_its_progress_in_the_log_only(built_fmus, tmp_path, capsys):
    """``--quiet``: nothing on stderr (no progress, no dashboard line); campaign.log still
    has the progress lines."""
    spec = write_spec(tmp_path, STATUS_SPEC.replace("samples = 10", "samples = 2"))
    out = tmp_path / "quiet"
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "1", "--fmus",
                 str(built_fmus), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    log = (out / "campaign.log").read_text()
    assert "dashboard: " in log and "campaign: 6/6 runs" in log


# -- arms of several sections (sections = n) --------------------------------------------------
TWO_SECTIONS = ROOT / "campaigns" / "study2_two_sections.toml"
TWO_SECTION_FACTORS = ["plant.K", "plant.m[1]", "plant.m[2]"]
#: the example's horizon here: 0.5 s, transient metrics only (the steady window starts at 2 s)
SHORT_STOP = 0.5


@pytest.fixture(scope="module")
def two_sections(built_fmus_2s, tmp_path_factory):
    """The example two-section spec through ``softarm campaign`` (2 workers, in process), its
    horizon cut to 0.5 s."""
    text = TWO_SECTIONS.read_text().replace("sections = 2\n",
                                            f"sections = 2\nstop = {SHORT_STOP}\n")
    spec_file = write_spec(tmp_path_factory.mktemp("spec_2s"), text, "two_sections.toml")
    out = tmp_path_factory.mktemp("two_sections")
    assert main(["campaign", str(spec_file), "--out", str(out), "--workers", "2",
                 "--fmus", str(built_fmus_2s), "--quiet"]) == 0
    return load_spec(spec_file), out


def test_sections_in_the_spec(tmp_path):
    spec = load_spec(TWO_SECTIONS)
    assert (spec.study, spec.sections, spec.controllers) == (2, 2, ("passivity", "adaptive"))
    assert [p.name for p in spec.factors] == TWO_SECTION_FACTORS
    assert load_spec(write_spec(tmp_path, STATUS_SPEC)).sections == 1  # the default
    for value, message in (("0", "sections = 0 must be a finite number > 0"),
                           ("1.5", "sections = 1.5 must be an integer"),
                           ('"two"', "sections = 'two' must be a number"),
                           ("99999999999", "sections = 99999999999 must be <= 100")):
        path = write_spec(tmp_path, f"sections = {value}\n" + STATUS_SPEC, f"s{value}.toml")
        with pytest.raises(SpecError, match=re.escape(message)):
            load_spec(path)


def test_a_spec_names_the_familys_variables(built_fmus, built_fmus_2s):
    """``plant.K`` is one factor over all six stiffnesses of two sections, ``plant.m[2]`` the
    upper section's mass; the one-section plant has no m[2]."""
    spec = load_spec(TWO_SECTIONS)
    loop = study_loop(2, spec.controllers, sections=2)
    assert loop.label == "study 2, 2 sections"
    assert {c: s.component("plant").fmu for c, s in loop.systems.items()} == {
        "passivity": "SoftArmPlant_2s", "adaptive": "SoftArmPlant_2s"}
    targets = check_parameters(spec, loop, built_fmus_2s)
    assert targets["plant.K"] == ("plant", tuple(f"K[{i}]" for i in range(1, 7)))
    assert targets["plant.m[2]"] == ("plant", ("m[2]",))
    with pytest.raises(SpecError, match=re.escape(
            "parameter 'plant.m[1]': the FMU SoftArmPlant (instance 'plant', controller "
            "'passivity') has no variable 'm[1]'")):
        check_parameters(spec, study_loop(2, spec.controllers), built_fmus)


def test_a_two_section_campaign_runs_two_section_loops(two_sections, built_fmus,
                                                       built_fmus_2s):
    """Every row is a two-section run: one of them recomputed here on the two-section loop
    with its drawn values gives the same metrics (bit for bit, but the wall time); the
    one-section loop with the same K and m gives others (the arm is twice as long: the
    scaled circle's transient error over 0.5 s is larger: measured 0.0771 against 0.0240 m
    for this draw's adaptive run). The manifest, summary and report say sections = 2."""
    spec, out = two_sections
    runs = rows(out)
    assert runs["run_id"].tolist() == [f"{d:06d}-{c}" for d in range(4)
                                       for c in ("passivity", "adaptive")]
    assert list(runs.columns) == ["run_id", "draw", "controller", "status", "error",
                                  *TWO_SECTION_FACTORS, *STUDY_METRICS, "worker"]
    assert (runs["status"] == "ok").all() and runs["rms_steady_m"].isna().all()
    assert (runs["max_abs_tau_N"] > 0).all() and (runs["rms_transient_m"] < 1.0).all()
    row = runs[runs["run_id"] == "000001-adaptive"].iloc[0]
    values = {f"K[{i}]": row["plant.K"] for i in range(1, 7)}
    values |= {"m[1]": row["plant.m[1]"], "m[2]": row["plant.m[2]"]}
    again = _metrics_of(2, "adaptive", 2, values, built_fmus_2s)
    for m in COMPARED:
        assert again[m] == row[m] or (math.isnan(again[m]) and math.isnan(row[m])), m
    one = _metrics_of(2, "adaptive", 1, {**{f"K[{i}]": row["plant.K"] for i in (1, 2, 3)},
                                         "m": row["plant.m[1]"]}, built_fmus)
    assert one["rms_transient_m"] < 0.5 * row["rms_transient_m"]
    assert json.loads((out / "spec.json").read_text())["sections"] == 2
    table = pd.read_csv(out / "summary.csv")
    assert table["sections"].tolist() == [2, 2] and table["n"].tolist() == [4, 4]
    report = (out / "report.md").read_text()
    assert "study 2's loop on an arm of 2 sections (sections = 2" in report
    assert "For 2 sections the claims below are new results" in report


def _metrics_of(study: int, controller: str, sections: int, plant: dict, fmu_dir) -> dict:
    """The campaign metrics of one run of the study's loop with the plant parameters set."""
    from dataclasses import replace

    from cosim.campaign.runner import study_metrics
    from cosim.studies import paper, scenarios

    system = scenarios.system(study, controller, sections=sections)
    system = replace(system, components=[
        replace(c, parameters={**c.parameters, **plant}) if c.name == "plant" else c
        for c in system.components])
    return study_metrics(study, system, paper.simulate(system, fmu_dir, SHORT_STOP))


def test_resume_of_a_campaign_recorded_before_sections(tmp_path):
    """A spec.json written before campaigns had sections is a one-section campaign's."""
    from cosim.campaign.driver import SPEC_RECORD, _check_resume, fingerprint
    from cosim.campaign.store import Store, schema

    spec = load_spec(write_spec(tmp_path, STATUS_SPEC))
    record = fingerprint(spec)
    record.pop("sections")
    out = tmp_path / "old"
    out.mkdir()
    (out / SPEC_RECORD).write_text(json.dumps(record))
    store = Store(out, schema([(n, False) for n in FACTORS], list(STUDY_METRICS)),
                  list(spec.controllers))
    _check_resume(spec, store, resume=True)  # accepted: the same campaign
    from dataclasses import replace

    with pytest.raises(SpecError, match="keys: sections"):
        _check_resume(replace(spec, sections=2), store, resume=True)
