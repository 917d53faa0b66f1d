"""A co-simulation system: named component instances of FMUs, their parameter values and the
connections between their variables. It is the one description that the SSP files, the
master, the cross-tool runs and the linear analysis all start from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Connection:
    """``source.output -> target.input`` between two component instances."""

    source: str
    output: str
    target: str
    input: str

    def __str__(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass
class ComponentSpec:
    """An instance ``name`` of the FMU ``fmu`` (a path, or a bare FMU model name resolved
    against the system's FMU folder) with parameter values by variable name."""

    name: str
    fmu: str
    parameters: dict[str, float | int | bool] = field(default_factory=dict)


@dataclass
class SystemSpec:
    """Components, connections and the default experiment (s)."""

    name: str
    components: list[ComponentSpec]
    connections: list[Connection]
    start_time: float = 0.0
    stop_time: float = 10.0
    step: float = 1e-3
    description: str = ""

    def component(self, name: str) -> ComponentSpec:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(f"system {self.name!r} has no component {name!r}")

    def fmu_path(self, component: ComponentSpec, fmu_dir: str | Path) -> Path:
        path = Path(component.fmu)
        if path.suffix != ".fmu":
            path = Path(fmu_dir) / f"{component.fmu}.fmu"
        return path


class InvalidSystem(ValueError):
    """A system that cannot be run as described (the message names the culprit)."""


def check_structure(system: SystemSpec) -> None:
    """Refuse what would otherwise run silently wrong: two components with one name, a
    connection to a component that does not exist, two connections into one input."""
    seen: set[str] = set()
    for comp in system.components:
        if comp.name in seen:
            raise InvalidSystem(f"system {system.name!r}: two components are named "
                                f"{comp.name!r}")
        seen.add(comp.name)
    drivers: dict[tuple[str, str], Connection] = {}
    for con in system.connections:
        for end in (con.source, con.target):
            if end not in seen:
                raise InvalidSystem(f"connection {con}: system {system.name!r} has no "
                                    f"component {end!r}")
        first = drivers.setdefault((con.target, con.input), con)
        if first is not con:
            raise InvalidSystem(f"system {system.name!r}: input {con.target}.{con.input} is "
                                f"driven by two connections ({first}; {con})")


def vector(name: str, size: int = 3) -> list[str]:
    """FMI names of a vector variable: name[1] .. name[size]."""
    return [f"{name}[{i}]" for i in range(1, size + 1)]


def connect(source: str, output: str, target: str, input_: str,
            size: int = 3) -> list[Connection]:
    """Element-wise connections of two vector variables."""
    return [Connection(source, o, target, i)
            for o, i in zip(vector(output, size), vector(input_, size))]
