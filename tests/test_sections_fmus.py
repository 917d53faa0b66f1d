"""Issue #19 point 3: the FMU families for arms of several sections, as FMUs.

``softarm build --sections N`` (``build_all(sections=N)``) builds every project FMU as
``<Name>_<N>s``: these tests load them through fmpy and hold them to what the one-section
FMUs have: validation clean (fmpy and fmu-manipulation-toolbox), the model identifier, the
description and the constant ``sections``, today's variable names sized 3N (N for the
per-section parameters), the one-section FMU's units, ranges, start values and
DefaultExperiment entry by entry, families loaded side by side in one process, FMU states
that restore bit-identical continuations, and hostile inputs refused with messages that name
the variable, the section and the value.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from fmi_testing import ERROR, Slave, status_of
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.runtime.build import family_name, fmu_scripts, fmu_sources
from cosim.runtime.fmu import FmuInstance
from softarm.sections import SectionedArm
from softarm.trajectory import TipPath

BLOCKS = [p.stem for p in fmu_scripts(fmu_sources()[0])]
SECTIONS = (2, 3)
#: one-section parameters that become one value per section (``m[1..N]``)
PER_SECTION = {"m", "L0", "r", "Ixx"}
#: vectors of three that stay three: positions in space, not per actuator
SPATIAL = {"tip", "tip_d", "centre", "tip_hold"}
#: start values that are lengths of the task, scaled to the arm (MODEL.md); checked apart
SCALED = {"SoftArmPlant": {"q0"}, "HighGainObserver": {"q_hat0", "y"},
          "TrajectoryGenerator": {"radius", "centre", "tip_hold"}}
#: what a family adds (N > 1), after which variable: the trajectory's redundancy rule
ADDED = {"TrajectoryGenerator": [("redundancy", "r")]}


def _split(name: str) -> tuple[str, int]:
    """(base, index) of an FMI name: ``q[2] -> ("q", 2)``, a scalar ``("g", 0)``."""
    m = re.fullmatch(r"(\w+)\[(\d+)\]", name)
    return (m.group(1), int(m.group(2))) if m else (name, 0)


def _bases(md) -> dict[str, list]:
    """Base name -> its variables, in value-reference order."""
    out: dict[str, list] = {}
    for v in md.modelVariables:
        out.setdefault(_split(v.name)[0], []).append(v)
    return out


def expected_size(base: str, one: int, sections: int) -> int:
    """The size in the family for ``sections`` of a one-section variable of size ``one``
    (0: a scalar): per section, per actuator, or as it is."""
    if base in PER_SECTION:
        return sections
    if base in SPATIAL or one == 0:
        return one
    return one * sections  # per actuator (3), or per estimate (theta_hat: 6)


@pytest.fixture(scope="module")
def one_section(built_fmus) -> dict[str, object]:
    return {n: read_model_description(str(built_fmus / f"{n}.fmu")) for n in BLOCKS}


def _fmu(folder: Path, block: str, sections: int) -> Path:
    return folder / f"{family_name(block, sections)}.fmu"


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_each_family_builds_every_block_and_validates_with_fmpy(family, sections):
    folder = family(sections)
    assert sorted(p.name for p in folder.glob("*.fmu")) == sorted(
        f"{b}_{sections}s.fmu" for b in BLOCKS)
    for block in BLOCKS:
        assert validate_fmu(str(_fmu(folder, block, sections))) == [], block


@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", BLOCKS)
def test_fmu_manipulation_toolbox_check_is_clean(family, sections, block):
    tool = shutil.which("fmutool") or pytest.fail("fmutool not found: pip install -e '.[test]'")
    done = subprocess.run([tool, "-input", str(_fmu(family(sections), block, sections)),
                           "-check"], capture_output=True, text=True, timeout=120)
    text = done.stdout + done.stderr
    assert done.returncode == 0, text
    assert "This FMU seems to be compliant with FMI-2.0." in text
    assert "No semantic error against the FMI-2 standard." in text
    assert "ERROR" not in text


# ------------------------------------------------------------------ the model description
@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", BLOCKS)
def test_identifier_description_and_sections_constant(family, one_section, sections, block):
    md = read_model_description(str(_fmu(family(sections), block, sections)))
    name = f"{block}_{sections}s"
    assert md.modelName == md.coSimulation.modelIdentifier == name
    one = one_section[block]
    # the block's own first line, then the section count, then the host requirements
    head = one.description.split(". Host requirements")[0].rstrip(".")
    assert md.description.startswith(f"{head} ({sections} sections). Host requirements: ")
    last = md.modelVariables[-1]
    assert (last.name, last.type, last.causality, last.variability, last.start) == (
        "sections", "Integer", "local", "constant", str(sections))
    assert [v.name for v in md.modelVariables].count("sections") == 1
    # the one-section FMU has it too, as its last variable: 1
    assert (one.modelVariables[-1].name, one.modelVariables[-1].start) == ("sections", "1")


def _scaled_start(block: str, base: str, sections: int) -> np.ndarray:
    """The start of a task length in the family (MODEL.md: the paper's task times
    lambda = N L0 / 0.15, q0 the uniform-curvature image of the scaled start)."""
    arm = SectionedArm.uniform(sections)
    scale, path = arm.task_scale, TipPath()
    if base in ("q0", "q_hat0", "y"):
        return arm.initial_q()
    return scale * np.atleast_1d(np.array({"radius": path.radius, "centre": path.centre,
                                           "tip_hold": path.hold_tip}[base], float))


@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", BLOCKS)
def test_variables_are_todays_sized_for_the_sections(family, one_section, sections, block):
    """Entry by entry against the one-section FMU: the same base names in the same order,
    each sized 3N per actuator, N per section (``m[1..N]``) or as it was (scalars, points in
    space); every element with the one-section element's type, causality, variability,
    initial, unit, min, max and (per actuator and per section: repeated) start; the task's
    lengths scaled to the arm."""
    md = read_model_description(str(_fmu(family(sections), block, sections)))
    one = one_section[block]
    fam_bases, one_bases = _bases(md), _bases(one)
    expected_order = list(one_bases)
    for added, after in ADDED.get(block, []):
        expected_order.insert(expected_order.index(after) + 1, added)
    assert list(fam_bases) == expected_order
    checked = 0
    for base, ones in one_bases.items():
        size_one = 0 if len(ones) == 1 and _split(ones[0].name)[1] == 0 else len(ones)
        fams = fam_bases[base]
        size = expected_size(base, size_one, sections)
        names = [base] if size == 0 else [f"{base}[{i}]" for i in range(1, size + 1)]
        assert [v.name for v in fams] == names, base
        for i, v in enumerate(fams, start=1):
            if size_one == 0 or base in PER_SECTION:
                ref = ones[0]
            elif base == "theta_hat":  # K_hat[1..3N] then D_hat[1..3N]
                half = 3 * sections
                ref = ones[(i - 1) % 3 + (0 if i <= half else 3)]
            else:
                ref = ones[(i - 1) % size_one]
            for attr in ("type", "causality", "variability", "initial", "unit", "min", "max",
                         "declaredType"):
                assert getattr(v, attr) == getattr(ref, attr), (v.name, attr)
            assert v.description and v.description.strip(), v.name
            if base == "sections":
                continue
            if base in SCALED.get(block, ()):
                value = _scaled_start(block, base, sections)
                assert float(v.start) == value[i - 1 if value.size > 1 else 0], v.name
            else:
                assert v.start == ref.start, (v.name, v.start, ref.start)
            checked += 1
    assert checked == sum(len(v) for b, v in fam_bases.items() if b != "sections") - sum(
        len(fam_bases[a]) for a, _ in ADDED.get(block, []))
    if block == "TrajectoryGenerator":  # uniform curvature, the one rule so far
        (rule,) = fam_bases["redundancy"]
        assert (rule.type, rule.causality, rule.variability, rule.start, rule.min,
                rule.max) == ("Integer", "parameter", "fixed", "1", "1", "1")


@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", BLOCKS)
def test_units_default_experiment_and_structure_are_todays(family, one_section, sections,
                                                           block):
    md = read_model_description(str(_fmu(family(sections), block, sections)))
    one = one_section[block]

    def units(d):
        return {u.name: tuple(getattr(u.baseUnit, a) for a in ("kg", "m", "s", "rad", "factor"))
                for u in d.unitDefinitions}

    assert units(md) == units(one)
    ex, ex1 = md.defaultExperiment, one.defaultExperiment
    assert (ex.startTime, ex.stopTime, ex.stepSize, ex.tolerance) == (
        ex1.startTime, ex1.stopTime, ex1.stepSize, ex1.tolerance)
    assert (md.coSimulation.canGetAndSetFMUstate, md.coSimulation.canSerializeFMUstate) == (
        True, True)

    # ModelStructure/Outputs: every output, in order, and each output's dependencies are
    # those of the one-section output it repeats: a dependency on one element of an input
    # (q_d[i]) stays on the same element, one on every element (all of q) takes all 3N
    def deps(d) -> dict[str, list[tuple[str, int]]]:
        return {u.variable.name: [_split(x.name) for x in u.dependencies] for u in d.outputs}

    fam, ref = deps(md), deps(one)
    assert list(fam) == [v.name for v in md.modelVariables if v.causality == "output"]
    fam_bases, one_bases = _bases(md), _bases(one)
    checked = 0
    for name, found in fam.items():
        base, i = _split(name)
        j = (i - 1) % 3 + 1 if i else 0
        if base == "theta_hat":  # K_hat[1..3N] then D_hat[1..3N]
            j = (i - 1) % 3 + (1 if i <= 3 * sections else 4)
        original = ref[f"{base}[{j}]" if i else base]
        assert {b for b, _ in found} == {b for b, _ in original}, name
        for dep in {b for b, _ in original}:
            one_idx = sorted(k for b, k in original if b == dep)
            fam_idx = sorted(k for b, k in found if b == dep)
            if one_idx == [0]:
                assert fam_idx == [0], (name, dep)
            elif len(one_idx) == len(one_bases[dep]):  # all of it
                assert fam_idx == list(range(1, len(fam_bases[dep]) + 1)), (name, dep)
            else:
                assert one_idx == [j] and fam_idx == [i], (name, dep, fam_idx)
            checked += 1
    if block.endswith("Controller") or block == "Sensor":  # direct feedthrough
        assert checked >= len(fam)


# ------------------------------------------------------------------ side by side
def _sections_constant(inst: FmuInstance) -> int:
    return inst.fmu.getInteger([inst.vr["sections"]])[0]


@pytest.mark.slow  # the quick subset stays under 2 minutes
def test_one_two_and_three_section_fmus_run_side_by_side(built_fmus, family):
    """Every block of the 1-, 2- and 3-section families and of the general ``_1s`` family
    instantiated in one process: each reads its own section count and sizes, the plants
    start at their own (scaled) tips, and a one-section plant loaded after the others steps
    as one loaded alone does."""
    folders = {(1, False): built_fmus, (1, True): family(1), (2, True): family(2),
               (3, True): family(3)}
    alone = Slave(built_fmus / "SoftArmPlant.fmu", "alone")  # loaded first: the reference
    alone.fmu.exitInitializationMode()
    tau = [f"tau[{i}]" for i in (1, 2, 3)]
    alone.set(dict(zip(tau, [40.0, 45.0, 50.0])))
    for k in range(20):
        alone.fmu.doStep(k * 1e-3, 1e-3)
    reference = alone.get([f"q[{i}]" for i in (1, 2, 3)])
    alone.close()
    instances = []
    try:
        for (sections, general), folder in folders.items():
            for block in BLOCKS:
                name = family_name(block, sections, general)
                inst = Slave(folder / f"{name}.fmu", f"side_{name}")
                inst.fmu.exitInitializationMode()
                instances.append((sections, block, inst))
        for sections, block, inst in instances:
            assert _sections_constant(inst) == sections, inst.name
            outputs = [v.name for v in inst.description.modelVariables
                       if v.causality == "output"]
            values = inst.get(outputs)
            assert np.isfinite(values).all(), inst.name
            if block == "SoftArmPlant":
                tip = inst.get(["tip[1]", "tip[2]", "tip[3]"])
                expected = SectionedArm.uniform(sections).initial_tip()
                np.testing.assert_allclose(tip, expected, rtol=0, atol=1e-12)
                assert len([n for n in outputs if n.startswith("q[")]) == 3 * sections
        for _, _, inst in instances:  # every instance steps
            inst.fmu.doStep(0.0, 1e-3)
        plant = Slave(built_fmus / "SoftArmPlant.fmu", "side_again")
        plant.fmu.exitInitializationMode()
        plant.set(dict(zip(tau, [40.0, 45.0, 50.0])))
        for k in range(20):
            plant.fmu.doStep(k * 1e-3, 1e-3)
        assert np.array_equal(plant.get([f"q[{i}]" for i in (1, 2, 3)]), reference)
        plant.close()
    finally:
        for _, _, inst in instances:
            inst.close()


# ------------------------------------------------------------------ FMU state
def _wave(k: int, i: int) -> float:
    return math.sin(0.01 * k + 0.7 * i)


#: inputs of each 2-section block at step k (6 actuators): a bent arm, forces that move it
DRIVES: dict[str, Callable[[int], dict[str, float]]] = {
    "SoftArmPlant": lambda k: {f"tau[{i}]": 40.0 + 15.0 * _wave(k, i) for i in range(1, 7)},
    "HighGainObserver": lambda k: {
        **{f"y[{i}]": 0.01 + 2e-3 * _wave(k, i) for i in range(1, 7)},
        **{f"tau[{i}]": 40.0 + 10.0 * _wave(k, -i) for i in range(1, 7)},
        **{f"h[{i}]": 0.5 * _wave(k, 2 * i) for i in range(1, 7)}},
    "Sensor": lambda k: {f"q[{i}]": 0.01 * _wave(k, i) for i in range(1, 7)},
    "AdaptivePassivityController": lambda k: {
        **{f"q_d[{i}]": 0.01 + 3e-3 * _wave(k, i) for i in range(1, 7)},
        **{f"qd_d[{i}]": 0.03 * _wave(k, i + 1) for i in range(1, 7)},
        **{f"qdd_d[{i}]": 0.1 * _wave(k, i + 2) for i in range(1, 7)},
        **{f"q[{i}]": 0.011 + 3e-3 * _wave(k, i + 0.3) for i in range(1, 7)},
        **{f"qd[{i}]": 0.02 * _wave(k, i + 1.3) for i in range(1, 7)}},
}


def _outputs(inst: FmuInstance) -> list[str]:
    return [v.name for v in inst.description.modelVariables if v.causality == "output"]


def _drive(inst: FmuInstance, block: str, start: int, steps: int) -> np.ndarray:
    """Steps start .. start+steps-1 under DRIVES[block]; every output after each step."""
    names = _outputs(inst)
    rows = []
    for k in range(start, start + steps):
        inst.set(DRIVES[block](k))
        inst.fmu.doStep(k * 1e-3, 1e-3)
        rows.append(inst.get(names))
    return np.array(rows)


@pytest.mark.parametrize("block", list(DRIVES))
def test_fmu_states_of_the_two_section_blocks_restore_bit_identical_continuations(
        fmus_2s, block):
    """get/set, and serialize/deserialize (into the same instance and into a fresh one):
    30 steps after the restored state are bit for bit the 30 steps after it was taken
    (the step path on, as by default: states cross it)."""
    path = fmus_2s / f"{block}_2s.fmu"
    inst = Slave(path, f"state_{block}")
    inst.fmu.exitInitializationMode()
    _drive(inst, block, 0, 30)
    state = inst.fmu.getFMUstate()
    after = _drive(inst, block, 30, 30)
    assert after.shape[1] == len(_outputs(inst)) and np.ptp(after, axis=0).max() > 0
    inst.fmu.setFMUstate(state)
    assert np.array_equal(_drive(inst, block, 30, 30), after)
    data = bytes(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    _drive(inst, block, 60, 7)  # elsewhere
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(data))
    assert np.array_equal(_drive(inst, block, 30, 30), after)
    fresh = Slave(path, f"state_{block}_fresh")
    fresh.fmu.exitInitializationMode()
    fresh.fmu.setFMUstate(fresh.fmu.deSerializeFMUstate(data))
    assert np.array_equal(_drive(fresh, block, 30, 30), after)
    for i in (inst, fresh):
        i.close()


def test_a_state_of_another_section_count_is_refused(built_fmus, fmus_2s, fmus_3s):
    """A 3-section plant's serialized state given to a 2-section plant (and a 1-section
    plant): refused when deserialized, naming both models; nothing changed."""
    three = Slave(fmus_3s / "SoftArmPlant_3s.fmu", "state_3s")
    three.fmu.exitInitializationMode()
    data = bytes(three.fmu.serializeFMUstate(three.fmu.getFMUstate()))
    for folder, model in ((fmus_2s, "SoftArmPlant_2s"), (built_fmus, "SoftArmPlant")):
        inst = Slave(folder / f"{model}.fmu", f"state_into_{model}")
        inst.fmu.exitInitializationMode()
        before = inst.get(_outputs(inst))
        assert status_of(inst.fmu.deSerializeFMUstate, data) == ERROR
        assert inst.log_text(ERROR).splitlines()[-1] == (
            "fmi2DeSerializeFMUstate: state refused, no FMU state made: it is a state of the "
            f"model 'SoftArmPlant_3s', this FMU is '{model}'")
        assert np.array_equal(inst.get(_outputs(inst)), before)
        inst.close()
    three.close()


# ------------------------------------------------------------------ hostile inputs
def _log_of(inst: FmuInstance, call, *args) -> tuple[int, list[str]]:
    """(status, the log lines of this call)."""
    before = len(inst.messages)
    try:
        call(*args)
        status = 0
    except Exception as exc:  # FMICallException
        status = exc.status
    return status, [m for _, m in inst.messages[before:]]


#: a section-2 input of each block that takes inputs
NAN_INPUTS = {"SoftArmPlant": "tau[5]", "HighGainObserver": "y[4]", "Sensor": "q[6]",
              "PDFLController": "q_d[4]", "PassivityController": "qd[5]",
              "AdaptivePassivityController": "q[6]", "KinematicController": "q_d[5]"}


@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", list(NAN_INPUTS))
def test_a_nan_input_is_refused_naming_it_and_changes_nothing(family, sections, block):
    name = NAN_INPUTS[block]
    base, i = _split(name)
    name = f"{base}[{i + 3 * (sections - 2)}]"  # the same actuator of the last section
    folder = family(sections)
    path = _fmu(folder, block, sections)
    reference, inst = (Slave(path, f"nan_{block}_{sections}_{w}") for w in ("ref", "hit"))
    for s in (reference, inst):
        s.fmu.exitInitializationMode()
        for k in range(5):
            s.fmu.doStep(k * 1e-3, 1e-3)
    outputs = _outputs(inst)
    status, lines = _log_of(inst, inst.fmu.setReal, [inst.vr[name]], [math.nan])
    assert status == ERROR and lines == [f"fmi2SetReal: {name} = nan is not finite"]
    for k in range(5, 10):  # the value was refused: the instance goes on as the reference
        for s in (reference, inst):
            s.fmu.doStep(k * 1e-3, 1e-3)
        assert np.array_equal(inst.get(outputs), reference.get(outputs))
    for s in (reference, inst):
        s.close()


def _refusal(path: Path, values: dict, name: str) -> list[str]:
    """The error lines of exitInitializationMode after setting ``values``."""
    inst = Slave(path, name)
    inst.set(values)
    status, lines = _log_of(inst, inst.fmu.exitInitializationMode)
    inst.close()
    assert status == ERROR, lines
    return lines


@pytest.mark.parametrize("sections", SECTIONS)
@pytest.mark.parametrize("block", ["SoftArmPlant", "HighGainObserver", "PDFLController",
                                   "PassivityController", "AdaptivePassivityController",
                                   "KinematicController"])
def test_a_negative_mass_of_section_2_is_refused_naming_it(family, sections, block):
    lines = _refusal(_fmu(family(sections), block, sections), {"m[2]": -1.0},
                     f"mass_{block}_{sections}")
    assert lines == ["fmi2ExitInitializationMode: invalid parameters: m[2] = -1.0 must be > 0"]


@pytest.mark.parametrize("section2", [[-0.2, -0.2, -0.2], [-0.15, -0.15, -0.15]],
                         ids=["crushed", "zero-length"])
@pytest.mark.parametrize("sections", SECTIONS)
def test_a_start_whose_section_2_has_no_length_is_refused_naming_q0_and_the_section(
        family, sections, section2):
    arm = SectionedArm.uniform(sections)
    q0 = arm.initial_q()
    q0[3:6] = section2
    L = 0.15 + (section2[0] + section2[1] + section2[2]) / 3.0  # section 2's, MODEL.md
    assert L <= 0
    lines = _refusal(_fmu(family(sections), "SoftArmPlant", sections),
                     {f"q0[{i}]": v for i, v in enumerate(q0.tolist(), start=1)},
                     f"q0_{sections}")
    assert lines == [f"fmi2ExitInitializationMode: invalid parameters: q0 = {q0.tolist()}: "
                     f"section 2: arc length L = {L} m must be > 0"]


@pytest.mark.parametrize("sections", SECTIONS)
def test_a_redundancy_rule_that_does_not_exist_is_refused(family, sections):
    lines = _refusal(_fmu(family(sections), "TrajectoryGenerator", sections),
                     {"redundancy": 2}, f"rule_{sections}")
    assert lines == ["fmi2ExitInitializationMode: invalid parameters: redundancy = 2 is not "
                     "one of 1 (uniform curvature)"]


@pytest.mark.parametrize("block", ["PDFLController", "PassivityController",
                                   "AdaptivePassivityController"])
def test_a_controller_input_outside_the_model_is_refused_naming_q(fmus_2s, block):
    """The measured q of section 2 crushed (arc length < 0): a law that evaluates the arm's
    model there cannot compute the force: fmi2Error naming the input q, the section and
    the arc length (not only the section). (The kinematic law K_kin (q_d - q) uses no
    model and computes its force.)"""
    inst = Slave(fmus_2s / f"{block}_2s.fmu", f"crushed_{block}")
    q = SectionedArm.uniform(2).initial_q()
    q[3:6] = -0.2
    inst.set({f"q[{i}]": v for i, v in enumerate(q.tolist(), start=1)})
    status, lines = _log_of(inst, inst.fmu.exitInitializationMode)
    L = 0.15 + (-0.2 + -0.2 + -0.2) / 3.0
    assert status == ERROR and len(lines) == 1, lines
    assert re.fullmatch(
        re.escape(f"fmi2ExitInitializationMode: ValueError: q = {q.tolist()}: section 2: arc "
                  f"length L = {L} m must be > 0 (") + r"blocks\.py:\d+ in compute_outputs\)",
        lines[0]), lines[0]
    inst.close()


def _xml_bounds(v) -> tuple:
    """(min, max) of a model variable as numbers (None when absent)."""
    cast = int if v.type == "Integer" else float
    return tuple(None if x is None else cast(x) for x in (v.min, v.max))


def test_every_bounded_parameter_of_the_last_section_is_refused_outside_its_range(fmus_2s):
    """As test_metadata for the one-section FMUs, on the 2-section family: the last element
    of every bounded parameter (K[6], m[2], ...) and every bounded scalar, just outside each
    side of its min/max, is refused at exitInitializationMode with the bound's message."""
    from test_metadata import _bound, _outside

    checked = 0
    for block in BLOCKS:
        md = read_model_description(str(_fmu(fmus_2s, block, 2)))
        last: dict[str, object] = {}
        for v in md.modelVariables:
            if v.causality == "parameter" and _bound(v.name) is not None:
                last[_split(v.name)[0]] = v  # the last element of each vector
        for v in last.values():
            bound = _bound(v.name)
            assert _xml_bounds(v) == (bound.min, bound.max), v.name
            for value in _outside(bound, v.type == "Integer"):
                lines = _refusal(_fmu(fmus_2s, block, 2), {v.name: value},
                                 f"bound_{block}_{v.name}_{value}")
                assert lines == ["fmi2ExitInitializationMode: invalid parameters: "
                                 f"{bound.message(v.name, value)}"], (block, v.name, lines)
                checked += 1
    print(f"{checked} refusals")
    assert checked >= 60
