"""A closed loop as ONE co-simulation FMU: fmpy's container FMU around the loop's FMUs.

``write_container(system, fmu_dir, "loop.fmu")`` packs the components of a
:class:`~cosim.runtime.system.SystemSpec` into a single FMI 2.0 co-simulation FMU with fmpy's
container runtime (``fmpy.container_fmu``: a compiled library that instantiates the nested
FMUs from its resources and exchanges their values itself). The container

- exposes every Real output of every component as an output named ``instance.variable``,
  the name of the results column of ``softarm run`` (``plant.q[1]``, ``controller.tau[2]``);
- exposes every parameter as ``instance.parameter`` whose start value is the system's value
  (the study's), else the FMU's default: the container applies the start values to the
  nested FMUs when it is instantiated, so a host needs no ParameterSet;
- exchanges the connections after every step in the order of the master's ``feedthrough``
  ordering (the connections sorted by the position of their source in the topological order
  of the direct-feedthrough dependencies). fmpy's runtime reads each connection's source and
  writes its target one connection at a time, so a controller's ``tau`` is read only after
  its inputs have been set to the same instant: the values at every communication point are
  those of :class:`~cosim.runtime.master.Master` with ``ordering="feedthrough"``.

Why fmpy's container and not fmu-manipulation-toolbox's: that one (``fmucontainer``) steps the
nested FMUs one after the other, each as "set inputs, doStep, get outputs", so an output that
feeds through (the controller's ``tau``, the sensor's ``y``) is read after the step with the
inputs of before it: the adaptive law's estimates, or the noise sample, lag one step behind
what ``softarm run`` computes. Its default (parallel) mode is Jacobi: one step of delay on
every connection.

The container runs with a fixed internal step (the system's step): a host must step it in
multiples of that step (fmpy's ``simulate_fmu`` with the DefaultExperiment's step, libcosim,
Ecos).
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import uuid
from pathlib import Path

from attrs import evolve
from fmpy.container_fmu import Configuration
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Connection
from fmpy.model_description import (
    CoSimulation,
    DefaultExperiment,
    ModelDescription,
    ModelVariable,
    Unknown,
)

from cosim.runtime.fmu import load_description
from cosim.runtime.master import feedthrough_order, real_interface
from cosim.runtime.startvalues import start_text
from cosim.runtime.system import SystemSpec, check_structure

#: the modelDescription's generationTool (the model identifier is fmpy's ``container_fmu``)
GENERATION_TOOL = "softarm-cosim export-fmu (fmpy container_fmu)"


class ContainerError(ValueError):
    """The system cannot be packed into one FMU (the message names the culprit)."""


def exchange_order(system: SystemSpec, descriptions: dict) -> list:
    """The connections in the order the master's feedthrough ordering exchanges them:
    sorted (stably) by the topological position of their source component."""
    depends = {name: real_interface(md)[1] for name, md in descriptions.items()}
    position = {name: i for i, name in enumerate(feedthrough_order(system, depends))}
    return sorted(system.connections, key=lambda c: position[c.source])


#: FMI 2 type names -> the container runtime's (FMI 3) names
_RUNTIME_TYPES = {"Real": "Float64", "Integer": "Int32"}


def _runtime_typed(v: ModelVariable) -> ModelVariable:
    """``v`` with the type name the container runtime reads for a connection: fmpy 0.3.32's
    ``write_configuration`` maps FMI 2 type names for variables but writes a connection's
    type as it is, and its runtime refuses ``Real`` (``unknown variant `Real` ``)."""
    return evolve(v, type=_RUNTIME_TYPES.get(v.type, v.type))


def _variables(descriptions: dict) -> dict[str, dict[str, ModelVariable]]:
    return {name: {v.name: v for v in md.modelVariables} for name, md in descriptions.items()}


def container_configuration(system: SystemSpec, fmu_dir: str | Path) -> Configuration:
    """fmpy's container Configuration of ``system`` (see the module doc); ContainerError
    names a component, parameter or connection that does not match its FMU."""
    try:
        check_structure(system)
    except ValueError as exc:
        raise ContainerError(str(exc)) from None
    paths = {c.name: system.fmu_path(c, fmu_dir) for c in system.components}
    for name, path in paths.items():
        if not path.is_file():
            raise ContainerError(f"component {name}: FMU {path} not found")
    descriptions = {name: load_description(path)[0] for name, path in paths.items()}
    by_name = _variables(descriptions)
    components = {name: Component(name=name, filename=paths[name],
                                  modelDescription=descriptions[name])
                  for name in paths}
    if len({p.stem for p in paths.values()}) != len(paths):
        raise ContainerError("two components use FMUs with the same file name: the container "
                             "extracts each FMU into resources/<file name>")

    # value reference 0 is the runtime's time; FMI Library (libcosim) refuses an independent
    # variable here ("Start attribute is required ..."), so it is a calculated local
    time = ModelVariable(name="time", type="Real", causality="local", variability="continuous",
                         initial="calculated", description="simulation time of the container")
    time.unit, time.canHandleMultipleSetPerTimeInstant = "s", False
    variables: list[ModelVariable] = [time]
    mappings: dict[ModelVariable, list] = {}
    outputs: list[Unknown] = []
    for comp in system.components:
        md, own = descriptions[comp.name], by_name[comp.name]
        unknown = set(comp.parameters) - set(own)
        if unknown:
            raise ContainerError(f"component {comp.name}: {paths[comp.name].name} has no "
                                 f"variable {sorted(unknown)[0]!r}")
        for v in md.modelVariables:
            if v.causality == "parameter":
                start = comp.parameters.get(v.name)
                exposed = evolve(v, name=f"{comp.name}.{v.name}", start=v.start if start is None
                                 else start_text(start, v.type, f"{comp.name}.{v.name}"))
            elif v.causality == "output" and v.type == "Real":
                # the container computes its outputs; they depend on no input of its own
                exposed = evolve(v, name=f"{comp.name}.{v.name}", initial=None, start=None)
                outputs.append(Unknown(variable=exposed))
            else:
                continue
            exposed.canHandleMultipleSetPerTimeInstant = False  # an ME attribute: omit it
            variables.append(exposed)
            mappings[exposed] = [(components[comp.name], v)]

    connections = []
    for con in exchange_order(system, descriptions):
        src = by_name[con.source].get(con.output)
        dst = by_name[con.target].get(con.input)
        if src is None or dst is None:
            missing = (con.source, con.output) if src is None else (con.target, con.input)
            raise ContainerError(f"connection {con}: {paths[missing[0]].name} has no "
                                 f"variable {missing[1]!r}")
        connections.append(Connection(startElement=components[con.source],
                                      startConnectors=[_runtime_typed(src)],
                                      endElement=components[con.target],
                                      endConnectors=[_runtime_typed(dst)]))

    units = {}
    for md in descriptions.values():
        for unit in md.unitDefinitions:
            units.setdefault(unit.name, unit)
    md = ModelDescription()
    md.fmiVersion, md.modelName = "2.0", system.name
    md.guid = md.instantiationToken = "{" + _token(system, paths) + "}"
    md.description = system.description or f"the closed loop {system.name} as one FMU"
    md.generationTool = GENERATION_TOOL
    md.variableNamingConvention = "structured"
    md.coSimulation = CoSimulation(modelIdentifier="container_fmu")
    md.coSimulation.needsExecutionTool = True  # the nested FMUs need their Python
    md.coSimulation.canHandleVariableCommunicationStepSize = True  # multiples of the step
    md.coSimulation.fixedInternalStepSize = system.step
    md.defaultExperiment = DefaultExperiment(startTime=str(system.start_time),
                                             stopTime=str(system.stop_time),
                                             stepSize=str(system.step))
    md.unitDefinitions = [units[n] for n in sorted(units)]
    md.modelVariables = variables
    md.outputs = outputs
    md.initialUnknowns = [Unknown(variable=u.variable) for u in outputs]
    return Configuration(parallelDoStep=False, modelDescription=md,
                         components=list(components.values()), connections=connections,
                         variableMappings=mappings)


def _token(system: SystemSpec, paths: dict[str, Path]) -> str:
    """A GUID from the system and the nested FMUs' GUIDs: the same loop, the same token."""
    h = hashlib.sha256(repr((system.name, system.step, [
        (c.name, load_description(paths[c.name])[0].guid, sorted(c.parameters.items()))
        for c in system.components], [str(c) for c in system.connections])).encode())
    return str(uuid.UUID(bytes=h.digest()[:16]))


def write_container(system: SystemSpec, fmu_dir: str | Path, path: str | Path) -> Path:
    """Write ``system`` as one co-simulation FMU at ``path`` (see the module doc);
    ContainerError or StartValueError (ValueErrors) name what does not match the FMUs."""
    path = Path(path)
    config = container_configuration(system, fmu_dir)
    work = Path(tempfile.mkdtemp(prefix="softarm_container_"))
    try:
        target = work / "Container.fmu"
        (work / "unzipped").mkdir()  # fmpy removes and recreates it
        create_container_fmu(config, work / "unzipped", target)
        shutil.move(str(target), path)  # an OSError when path's folder does not exist
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return path


__all__ = ["write_container", "container_configuration", "exchange_order", "ContainerError"]
