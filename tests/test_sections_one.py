"""Issue #19 point 2 (MODEL.md: "n = 1 is the one-section model exactly"): the general
n-section code at one section, built as the family ``<Name>_1s`` (``build_all(sections=1,
general=True)``), against today's one-section FMUs, over whole FMU trajectories.

- Closed loops: every controller of studies 1-4 for 1 s through the master, today's FMUs
  against the ``_1s`` ones in the same loop: every signal agrees to 1e-12 relative
  (``departure`` of test_kernels: max over time of the difference, relative to the signal's
  largest magnitude).
- Study 4's adaptive_sigma loop amplifies rounding (gamma 1e6; test_kernels' docstring): its
  closed loop is no statement about the FMUs (measured: 1.3e-9 relative at 1 s, 1.3e-5 at
  2 s), so there, and for every other study-4 loop too, each FMU is replayed on the inputs
  it got in today's loop (2 s): every block's outputs agree to 1e-12, the sensor and the
  trajectory bit for bit.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_kernels import departure, replay

from cosim.runtime.master import Master
from cosim.runtime.system import SystemSpec
from cosim.studies import scenarios

BOUND = 1e-12
#: the closed loops that amplify rounding (see the module doc): replayed instead
AMPLIFYING = {(4, "adaptive_sigma")}


def general(system: SystemSpec) -> SystemSpec:
    """``system`` with every component's FMU the general code at one section."""
    return replace(system, components=[replace(c, fmu=f"{c.fmu}_1s")
                                       for c in system.components])


def _loops():
    for number in (1, 2, 3, 4):
        for controller in scenarios.study(number).controllers:
            if (number, controller) not in AMPLIFYING:
                yield number, controller


@pytest.mark.parametrize(("number", "controller"), list(_loops()))
def test_closed_loops_of_the_general_code_are_todays(built_fmus, fmus_1s, number,
                                                     controller):
    system = scenarios.system(number, controller)
    today = Master(system, built_fmus, progress=False).run(stop_time=1.0)
    other = Master(general(system), fmus_1s, progress=False).run(stop_time=1.0)
    assert today.error is None and other.error is None
    assert other.columns == today.columns and len(today.rows) == 1001
    worst = departure(today.data, other.data)
    print(f"study {number} {controller}: _1s vs today {worst:.3g} relative over "
          f"{len(today.columns) - 1} signals, 1 s")
    assert worst <= BOUND


@pytest.mark.parametrize("controller", scenarios.study(4).controllers)
def test_every_fmu_of_study4_replayed_on_todays_inputs_is_todays(built_fmus, fmus_1s,
                                                                 controller):
    system = scenarios.system(4, controller)
    loop = Master(system, built_fmus, progress=False).run(stop_time=2.0)
    assert loop.error is None and len(loop.rows) == 2001
    mirror = general(system)
    for comp in system.components:
        ours = replay(built_fmus, system, comp, loop.columns, loop.rows)
        theirs = replay(fmus_1s, mirror, mirror.component(comp.name), loop.columns, loop.rows)
        assert Path(mirror.fmu_path(mirror.component(comp.name), fmus_1s)).stem == \
            f"{comp.fmu}_1s"
        worst = departure(ours, theirs)
        print(f"study 4 {controller}: {comp.name} ({comp.fmu}_1s) {worst:.3g} relative over "
              f"{len(loop.rows)} points")
        assert np.ptp(ours, axis=0).max() > 0, comp.name  # it moves: a real comparison
        if comp.name in ("sensor", "trajectory"):  # no chain code: the same floats
            assert np.array_equal(ours, theirs), comp.name
        assert worst <= BOUND, comp.name
