"""The benchmark's instruments measure what they claim: the in-process loop does the
co-simulation's work, and the FMI floor has the real system's interface."""

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.bench.fmi_cost import DirectLoop, floor_system, heaviest_system
from cosim.runtime.master import Master
from cosim.studies import scenarios


def test_direct_loop_reproduces_the_cosimulation(built_fmus):
    """Same classes, same order, no FMI: the same numbers up to rounding. (BLAS kernels round
    differently with array alignment, a few ulps, and the adaptive loop with gamma = 1e6
    amplifies that by ~10x per step, so its horizon is 10 steps.)"""
    system = heaviest_system(stop=0.01)
    cosim = Master(system, built_fmus, progress=False).run().data
    direct = DirectLoop(system, built_fmus).run(0.01, system.step)
    assert cosim.shape == direct.shape
    np.testing.assert_allclose(direct, cosim, rtol=1e-13, atol=1e-15)
    calm = scenarios.system(1, "pdfl")
    calm.stop_time = 0.2
    cosim = Master(calm, built_fmus, progress=False).run().data
    # atol: a few ulps of values of order 1e-2 (a tau or tip coordinate crossing zero)
    np.testing.assert_allclose(DirectLoop(calm, built_fmus).run(0.2, calm.step), cosim,
                               rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("kind", ["base", "stock", "null"])
@pytest.mark.slow
def test_floor_fmus_have_the_interface_of_the_real_ones(built_fmus, tmp_path, kind):
    system = heaviest_system(stop=0.01)
    floor = floor_system(system, built_fmus, tmp_path, kind=kind)
    for real, fake in zip(system.components, floor.components):
        md_real = read_model_description(str(system.fmu_path(real, built_fmus)))
        md_fake = read_model_description(fake.fmu)

        def io(md):
            return sorted((v.name, v.causality) for v in md.modelVariables
                          if v.causality in ("input", "output"))

        assert io(md_real) == io(md_fake), real.name

        def feedthrough(md):
            return {u.variable.name: bool(u.dependencies) for u in md.outputs}

        assert feedthrough(md_real) == feedthrough(md_fake), real.name
    result = Master(floor, built_fmus, progress=False).run()
    assert len(result.rows) == 11
    real_columns = Master(system, built_fmus, progress=False).run(stop_time=0.001).columns
    assert result.columns == real_columns  # the same plan: same outputs, same order


def test_the_jit_port_is_the_plant_model():
    """``softarm bench --jit`` times numba's compilation of the plant step; its gain is the
    model's only if the compiled step is the model's step: with and without hysteresis, over
    1 s of 1 ms steps, to rounding. A 1 % error in one stiffness is seen."""
    from cosim.bench.jit import _K, compiled_kernels, departure
    from softarm.parameters import ArmParameters
    from softarm.plant import SoftArmModel

    _, ros2_step = compiled_kernels()
    for hysteresis in (True, False):
        model = SoftArmModel(ArmParameters(hysteresis=hysteresis))
        assert departure(ros2_step, model) < 1e-13, hysteresis

    def stiffer(y, tau, h, c, series):
        c = c.copy()
        c[_K] *= 1.01
        return ros2_step(y, tau, h, c, series)

    assert departure(stiffer, SoftArmModel()) > 1e-4


def test_bare_fmus_have_the_plants_interface(built_fmus, tmp_path):
    """The floor's two references (pythonfmu's own base class, and C with no Python bridge)
    are valid FMUs with as many inputs and outputs as the plant, so their call costs compare
    with the plant's."""
    from fmpy.validation import validate_fmu

    from cosim.bench.fmi_cost import bare_c_fmu, bare_pythonfmu_fmu, exchange_call_us

    plant = read_model_description(str(built_fmus / "SoftArmPlant.fmu"))

    def counts(md):
        return [sum(v.causality == c and v.type == "Real" for v in md.modelVariables)
                for c in ("input", "output")]

    bare_c = bare_c_fmu(tmp_path)
    if bare_c is None:
        pytest.skip("no C compiler, or not 64-bit Linux: no bare C FMU")
    stock = bare_pythonfmu_fmu(tmp_path)
    for fmu in (stock, bare_c):
        assert validate_fmu(str(fmu)) == [], fmu.name
        assert counts(read_model_description(str(fmu))) == counts(plant) == [3, 12]
        # fmpy raises unless every call is OK; the stock FMU away from '+' or 'é' in TMPDIR
        exchange_call_us(fmu, calls=10, repeats=1, stock_pythonfmu=fmu is stock)


def test_bench_jit_without_numba_says_so_before_measuring(monkeypatch, capsys, tmp_path):
    """No numba: exit status 2 and the install command, before any FMU is built or timed."""
    import argparse

    import cosim.bench.jit
    from cosim.bench import suite as bench

    monkeypatch.setattr(cosim.bench.jit, "numba_available", lambda: False)
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--jit", "--fmus", str(tmp_path / "none")])
    assert bench.run(args) == 2
    assert capsys.readouterr().err == (
        "softarm bench --jit: numba is not installed; install the jit extra: "
        "python3 -m pip install -e '.[jit]'\n")
    assert not (tmp_path / "none").exists()


@pytest.mark.slow
def test_the_yardstick_is_the_cosimulated_loop(built_fmus):
    """The compiled whole loop (``softarm bench``'s yardstick) steps the same physics through
    the same exchange: the plant's q over 0.3 s equals the co-simulation's to rounding (the
    loop amplifies last-bit differences only after 0.5 s, see tests/test_kernels.py)."""
    from cosim.bench import yardstick

    args = yardstick.loop_arguments(built_fmus)
    q, cpu = yardstick.run(args, 0.3)
    system = heaviest_system(stop=0.3)
    cosim = Master(system, built_fmus, progress=False).run().signal("plant", "q", 3)
    assert q.shape == (300, 3) and cpu > 0
    np.testing.assert_allclose(q, cosim[:300], rtol=1e-12, atol=1e-15)
    assert np.ptp(q[:, 0]) > 1e-3  # the arm moved: the comparison is not of constants
