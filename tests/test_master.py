"""The fmpy master: closed-form loops, time grid, ordering, algebraic loops, rollback,
failures, reproducibility, and the CLI around it."""

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.runtime.master import AlgebraicLoopError, CoSimulationError, Master
from cosim.runtime.ssp import read_system, write_ssd, write_ssp
from cosim.runtime.system import ComponentSpec, Connection, SystemSpec, connect, vector
from cosim.studies import scenarios
from softarm.controllers import PDFLController, Reference

ROOT = Path(__file__).resolve().parents[1]
#: the CLI children run this checkout's code (the editable install may point elsewhere)
CHILD_ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "components")]))

X0 = [1.0, -2.0, 0.5]


def integrator_loop(k_gain, step, stop, h_max=1e3, u_max=1e3):
    """x' = k x as two FMUs: A integrates u (state output, no feedthrough), B: y = k u."""
    return SystemSpec(
        "loop",
        [ComponentSpec("A", "Gain", {**dict(zip(vector("integral0"), X0)), "h_max": h_max,
                                     "u_max": u_max}),
         ComponentSpec("B", "Gain", {"k": k_gain})],
        connect("A", "integral", "B", "u") + connect("B", "y", "A", "u"),
        stop_time=stop, step=step)


def test_feedthrough_ordering_matches_the_closed_form(built_fmus):
    """With B evaluated after A at each instant, A's explicit Euler sees y_k = k x_k:
    x_k = (1 + k h)^k x_0 exactly (Gain's negative k needs k > 0: use y = -k u via A.u)."""
    k, h = 0.5, 0.01
    result = Master(integrator_loop(k, h, 1.0), built_fmus).run()
    n = np.arange(len(result.rows))[:, None]
    expected = (1 + k * h) ** n * np.array(X0)
    np.testing.assert_allclose(result.signal("A", "integral", 3), expected, rtol=1e-13)
    np.testing.assert_allclose(result.signal("B", "y", 3), k * expected, rtol=1e-13)


def test_jacobi_ordering_matches_the_closed_form(built_fmus):
    """Jacobi: B's output read at t_k was computed from A's state at t_(k-1) (libcosim's
    initialization makes it current at t_0): x_1 = (1 + k h) x_0, x_(n+1) = x_n + k h x_(n-1)."""
    k, h, steps = 0.5, 0.01, 100
    result = Master(integrator_loop(k, h, steps * h), built_fmus, ordering="jacobi").run()
    x = [np.array(X0), (1 + k * h) * np.array(X0)]
    for _ in range(steps - 1):
        x.append(x[-1] + k * h * x[-2])
    np.testing.assert_allclose(result.signal("A", "integral", 3), np.array(x), rtol=1e-13)
    lagged = np.array([x[0]] + x[:-1])  # B.y at t_n = k x_(n-1), and k x_0 at t_0
    np.testing.assert_allclose(result.signal("B", "y", 3), k * lagged, rtol=1e-13)


def test_time_grid_has_no_drift_and_ends_exactly_at_the_stop_time(built_fmus):
    result = Master(integrator_loop(0.01, 0.1, 100.0), built_fmus).run()
    t = result.column("time")
    assert len(t) == 1001
    np.testing.assert_array_equal(t, np.arange(1001) * 0.1)  # t_k = t0 + k h, not a sum
    assert t[-1] == 100.0
    uneven = Master(integrator_loop(0.1, 1e-3, 0.0105), built_fmus).run()
    t = uneven.column("time")
    assert t[-1] == 0.0105 and len(t) == 12  # ten full steps, one of 0.5 ms
    assert t[-2] == pytest.approx(0.010, abs=0)


def test_feedthrough_ordering_gives_the_controller_the_same_instant_measurement(built_fmus):
    system = scenarios.system(1, "pdfl")
    system.stop_time = 0.05
    result = Master(system, built_fmus).run()
    law = PDFLController()
    for k in (0, 7, 30, len(result.rows) - 1):
        ref = Reference(*(result.signal("trajectory", n, 3)[k] for n in ("q_d", "qd_d", "qdd_d")))
        q, qd = result.signal("plant", "q", 3)[k], result.signal("plant", "qd", 3)[k]
        np.testing.assert_allclose(result.signal("controller", "tau", 3)[k],
                                   law.force(ref, q, qd, np.zeros(3)), rtol=1e-14, atol=1e-12)


def test_jacobi_ordering_delays_the_controller_by_one_step(built_fmus):
    system = scenarios.system(1, "pdfl")
    system.stop_time = 0.05
    ft = Master(system, built_fmus).run()
    jac = Master(system, built_fmus, ordering="jacobi").run()
    assert np.abs(ft.signal("plant", "q", 3) - jac.signal("plant", "q", 3)).max() > 1e-4


def test_algebraic_loop_is_detected_and_named(built_fmus):
    system = SystemSpec(
        "algebraic",
        [ComponentSpec("B", "Gain"), ComponentSpec("C", "Gain")],
        connect("B", "y", "C", "u") + connect("C", "y", "B", "u"), stop_time=0.1, step=0.01)
    with pytest.raises(AlgebraicLoopError) as info:
        Master(system, built_fmus).run()
    message = str(info.value)
    assert "algebraic loop through direct-feedthrough blocks" in message
    assert "B.y[1] -> C.u[1]" in message and "C.y[1] -> B.u[1]" in message
    # Jacobi breaks the loop with its one-step delay: it runs
    Master(system, built_fmus, ordering="jacobi").run()


def test_rollback_on_discard_reproduces_the_unrejected_run(built_fmus):
    """A rejects steps over 1 ms: at 2 ms with rollback every step is redone in two halves,
    which must give exactly the run made with 1 ms steps."""
    rejected = Master(integrator_loop(0.5, 2e-3, 0.1, h_max=1e-3), built_fmus,
                      rollback=True).run()
    reference = Master(integrator_loop(0.5, 1e-3, 0.1), built_fmus).run()
    np.testing.assert_array_equal(rejected.signal("A", "integral", 3),
                                  reference.signal("A", "integral", 3)[::2])
    with pytest.raises(CoSimulationError, match="returned fmi2Discard from fmi2DoStep"):
        Master(integrator_loop(0.5, 2e-3, 0.1, h_max=1e-3), built_fmus).run()


@pytest.mark.slow
def test_failure_keeps_the_partial_results_and_names_the_fmu(built_fmus, tmp_path):
    """x grows as e^(t/2)*2; A refuses |u| > 3 (fmi2Discard) about 3 s in."""
    system = integrator_loop(0.5, 0.01, 10.0, u_max=3.0)
    with pytest.raises(CoSimulationError) as info:
        Master(system, built_fmus).run()
    message, partial = str(info.value), info.value.result
    assert message.startswith("A (Gain.fmu) returned fmi2Discard from fmi2DoStep at t = ")
    assert "step rejected: |u| = " in message and "exceeds u_max = 3" in message
    t_fail = float(message.split("at t = ")[1].split(" s")[0])
    assert 2.0 < t_fail < 4.0
    assert partial.column("time")[-1] == pytest.approx(t_fail)
    assert len(partial.rows) == round(t_fail / 0.01) + 1
    # the CLI writes those rows too and exits 1
    ssp = write_ssp(system, built_fmus, tmp_path / "failing.ssp")
    out = tmp_path / "out"
    cli = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(ssp), "--out", str(out)],
                         capture_output=True, text=True, env=CHILD_ENV)
    assert cli.returncode == 1
    assert "A (Gain.fmu) returned fmi2Discard" in cli.stderr
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    assert len(rows) - 1 == len(partial.rows)
    assert rows[0][0] == "time" and "A.integral[1]" in rows[0]


@pytest.mark.parametrize("ordering", ["feedthrough", "jacobi"])
def test_output_interval_records_every_kth_row_of_the_full_run(built_fmus, ordering):
    """Between recorded points only connected outputs are read: the FMUs see the same calls
    with the same values, so the rows are those of the full record, bit for bit, and the
    last point (not a multiple of k) is always recorded."""
    system = scenarios.system(4, "adaptive_sigma")
    system.stop_time = 0.0505
    full = Master(system, built_fmus, ordering=ordering, progress=False).run()
    sparse = Master(system, built_fmus, ordering=ordering, progress=False,
                    output_interval=7).run()
    assert sparse.columns == full.columns
    expected = full.rows[::7] + ([full.rows[-1]] if (len(full.rows) - 1) % 7 else [])
    assert sparse.rows == expected
    assert sparse.rows[-1][0] == 0.0505


@pytest.mark.parametrize("value", [0, -3, 2.5, True])
def test_output_interval_must_be_a_positive_integer(built_fmus, value):
    with pytest.raises(ValueError) as info:
        Master(integrator_loop(0.5, 0.01, 1.0), built_fmus, output_interval=value)
    assert str(info.value) == (f"output interval = {value!r} must be an integer >= 1 "
                               "(record every k-th step)")


@pytest.mark.slow
def test_same_seed_same_numbers(built_fmus):
    runs = []
    for seed in (3, 3, 4):
        system = scenarios.system(4, "adaptive_sigma", seed=seed)
        system.stop_time = 0.05
        runs.append(Master(system, built_fmus).run().data)
    assert runs[0].tobytes() == runs[1].tobytes()
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.slow
def test_ssp_round_trip_and_cli_run(built_fmus, tmp_path):
    system = scenarios.system(2, "adaptive")
    path = write_ssp(system, built_fmus, tmp_path / "s2.ssp")
    back, _ = read_system(path)
    assert [c.name for c in back.components] == [c.name for c in system.components]
    assert back.connections == system.connections
    assert back.component("controller").parameters == system.component("controller").parameters
    assert (back.step, back.stop_time) == (system.step, system.stop_time)
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(path))  # schema-validated
    assert len(ssd.system.elements) == 3
    out = tmp_path / "run"
    cli = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(path), "--stop", "0.02",
                          "--out", str(out)], capture_output=True, text=True, env=CHILD_ENV)
    assert cli.returncode == 0, cli.stderr
    with open(out / "results.csv") as f:
        header = next(csv.reader(f))
    assert header[0] == "time"
    assert {"plant.tip[1]", "controller.tau[3]", "controller.theta_hat[6]",
            "trajectory.qdd_d[2]"} <= set(header)
    sparse = tmp_path / "sparse"
    cli = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(path), "--stop", "0.02",
                          "--out", str(sparse), "--output-interval", "5"],
                         capture_output=True, text=True)
    assert cli.returncode == 0, cli.stderr
    with open(out / "results.csv") as full, open(sparse / "results.csv") as every_5th:
        assert list(csv.reader(every_5th)) == [r for i, r in enumerate(csv.reader(full))
                                               if i == 0 or (i - 1) % 5 == 0]


def test_bare_ssd_with_fmus_beside_it_runs_like_the_archive(built_fmus, tmp_path):
    system = scenarios.system(1, "passivity")
    system.stop_time = 0.02
    ssd = write_ssd(system, built_fmus, tmp_path / "loop.ssd")
    back, _ = read_system(ssd)
    from_ssd = Master(back, built_fmus).run()
    archive, _ = read_system(write_ssp(system, built_fmus, tmp_path / "loop.ssp"))
    np.testing.assert_array_equal(from_ssd.data, Master(archive, built_fmus).run().data)


@pytest.mark.slow
def test_bad_system_files_get_clear_errors(built_fmus, tmp_path):
    bad = tmp_path / "bad.ssd"
    bad.write_text("<not xml")
    cli = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(bad)],
                         capture_output=True, text=True, env=CHILD_ENV)
    assert cli.returncode == 2 and "not valid XML" in cli.stderr
    missing = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(tmp_path / "x.ssp")],
                             capture_output=True, text=True, env=CHILD_ENV)
    assert missing.returncode == 2 and "system file not found" in missing.stderr
    # an .ssd whose FMU is not beside it, and a connection to a component that is not there
    system = scenarios.system(1, "passivity")
    gone = tmp_path / "gone"
    shutil.copytree(built_fmus, gone)
    ssd = write_ssd(system, gone, gone / "loop.ssd")
    (gone / "SoftArmPlant.fmu").unlink()
    gone = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(ssd)],
                          capture_output=True, text=True, env=CHILD_ENV)
    assert gone.returncode == 2 and "FMU not found" in gone.stderr, gone.stderr
    assert "Traceback" not in gone.stderr
    system.connections.append(Connection("plant", "q[1]", "nobody", "u"))
    with pytest.raises(ValueError, match="plant.q\\[1\\] -> nobody.u: system .* has no "
                                         "component 'nobody'"):
        Master(system, built_fmus).run()
