"""The campaign spec (TOML), parsed and checked against the loop's FMUs before anything runs.

Keys (issue #14)::

    study = 2                          # the base loop: a study's system with its parameters
    sections = 1                       # optional: the arm's sections (the FMU family <Name>_<n>s)
    controllers = ["pdfl", "passivity", "adaptive"]
    stop = 10.0                        # s, optional (the study's horizon by default)
    step = 1e-3                        # s, optional
    samples = 500                      # draws (for "sobol": Saltelli's base sample N)
    design = "monte-carlo"             # "monte-carlo" | "latin-hypercube" | "sobol"
    seed = 1
    [parameters]                       # instance.variable = distribution
    "plant.K[1]" = { dist = "uniform", low = 1200.0, high = 2200.0 }
    "plant.m"    = { dist = "normal", mean = 0.2, std = 0.02 }
    "sensor.seed" = { dist = "integers", low = 0, high = 1000000 }   # high excluded (numpy)
    "plant.D"    = { dist = "uniform", low = 66.0, high = 154.0 }    # D[1], D[2], D[3]: one factor
    "plant.hysteresis" = { value = true }                            # a fixed override

A name without an index that the FMU declares as a vector (``plant.D`` for ``D[1..3]``) is ONE
factor that sets every element to the same drawn value. With ``sections = n`` the loop is the
study's for an arm of n sections (``scenarios.system(..., sections=n)``) and names are the
family's variables: ``plant.K`` is all 3n stiffnesses, ``plant.m[2]`` the second section's mass,
``plant.m`` every section's. ``{ value = x }`` fixes a parameter for
every run (not a factor). Every problem is a :class:`SpecError` with a one-line message naming
the key and the spec file.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

from cosim.runtime.master import INTEGER_MAX, INTEGER_MIN

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DESIGNS = ("monte-carlo", "latin-hypercube", "sobol")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "integers": ("low", "high")}
TOP_KEYS = {"study", "sections", "controllers", "stop", "step", "samples", "design", "seed",
            "parameters"}


class SpecError(ValueError):
    """A one-line message naming the offending key, its value and the spec file."""


@dataclass(frozen=True)
class Parameter:
    """One ``[parameters]`` entry: a distribution (a factor of the design) or a fixed value."""

    name: str  # instance.variable as written in the spec (also the runs.parquet column)
    dist: str | None = None  # None: fixed ``value``
    args: tuple[float, ...] = ()  # (low, high) | (mean, std) | (low, high) per DISTRIBUTIONS
    value: float | int | bool | None = None

    @property
    def instance(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def variable(self) -> str:
        return self.name.split(".", 1)[1]

    def support(self) -> tuple[float, float]:
        """Smallest and largest value the entry can produce."""
        if self.dist is None:
            return float(self.value), float(self.value)
        if self.dist == "normal":
            return -math.inf, math.inf
        low, high = self.args
        return (low, high - 1) if self.dist == "integers" else (low, high)


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign; ``source`` names where it came from (for messages)."""

    study: int
    controllers: tuple[str, ...]
    samples: int
    design: str
    seed: int
    parameters: tuple[Parameter, ...]
    stop: float | None = None
    step: float = 1e-3
    source: str = "<spec>"
    sections: int = 1  # the arm's sections: the loop of the FMU family <Name>_<n>s

    @property
    def factors(self) -> tuple[Parameter, ...]:
        """The drawn parameters, in spec order (the design's dimensions)."""
        return tuple(p for p in self.parameters if p.dist is not None)

    @property
    def fixed(self) -> dict[str, float | int | bool]:
        return {p.name: p.value for p in self.parameters if p.dist is None}


def _number(where: str, key: str, value, kind=float, positive=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: {key} = {value!r} must be a number")
    if kind is int and value != int(value):
        raise SpecError(f"{where}: {key} = {value!r} must be an integer")
    value = kind(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise SpecError(f"{where}: {key} = {value!r} must be a finite number"
                        + (" > 0" if positive else ""))
    return value


def _parameter(where: str, name: str, entry) -> Parameter:
    key = f"parameters.{name!r}"
    if name.count(".") < 1 or not all(name.split(".", 1)):
        raise SpecError(f"{where}: parameter {name!r} must be written instance.variable, "
                        "e.g. \"plant.K[1]\"")
    if not isinstance(entry, dict):
        raise SpecError(f"{where}: {key} = {entry!r} must be a table such as "
                        "{ dist = \"uniform\", low = 1.0, high = 2.0 } or { value = 1.0 }")
    if "value" in entry:
        if set(entry) != {"value"}:
            raise SpecError(f"{where}: {key} has 'value' and {sorted(set(entry) - {'value'})}:"
                            " give either a value or a distribution")
        value = entry["value"]
        if not isinstance(value, bool):
            value = _number(where, f"{key}.value", value,
                            int if isinstance(value, int) else float)
        return Parameter(name, value=value)
    dist = entry.get("dist")
    if dist not in DISTRIBUTIONS:
        raise SpecError(f"{where}: {key}.dist = {dist!r} must be one of "
                        f"{', '.join(DISTRIBUTIONS)} (or give {{ value = ... }})")
    names = DISTRIBUTIONS[dist]
    unknown = set(entry) - {"dist", *names}
    missing = [n for n in names if n not in entry]
    if unknown or missing:
        raise SpecError(f"{where}: {key} ({dist}) needs exactly the keys {', '.join(names)}"
                        + (f"; unknown {sorted(unknown)}" if unknown else "")
                        + (f"; missing {missing}" if missing else ""))
    kind = int if dist == "integers" else float
    a, b = (_number(where, f"{key}.{n}", entry[n], kind) for n in names)
    if dist == "normal" and not b > 0:
        raise SpecError(f"{where}: {key}.std = {b!r} must be > 0")
    if dist != "normal" and not b > a:
        raise SpecError(f"{where}: {key}.high = {b!r} must be > low = {a!r}")
    return Parameter(name, dist=dist, args=(a, b))


def parse_spec(data: dict, source: str = "<spec>") -> CampaignSpec:
    """A :class:`CampaignSpec` from the TOML's dict (SpecError on any problem)."""
    from cosim.studies import scenarios

    where = source
    unknown = set(data) - TOP_KEYS
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; "
                        f"allowed: {', '.join(sorted(TOP_KEYS))}")
    for key in ("study", "controllers", "samples", "design", "seed", "parameters"):
        if key not in data:
            raise SpecError(f"{where}: missing key {key!r}")
    number = _number(where, "study", data["study"], int)
    try:
        s = scenarios.study(number)
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None
    controllers = data["controllers"]
    if (not isinstance(controllers, list) or not controllers
            or not all(isinstance(c, str) for c in controllers)):
        raise SpecError(f"{where}: controllers = {controllers!r} must be a non-empty list of "
                        f"names, e.g. {list(s.controllers)!r}")
    if len(set(controllers)) != len(controllers):
        raise SpecError(f"{where}: controllers = {controllers!r} lists a controller twice")
    for c in controllers:
        try:
            scenarios.check_controller(s, c)
        except ValueError as exc:
            raise SpecError(f"{where}: controllers: {exc}") from None
    design = data["design"]
    if design not in DESIGNS:
        raise SpecError(f"{where}: design = {design!r} must be one of {', '.join(DESIGNS)}")
    samples = _number(where, "samples", data["samples"], int, positive=True)
    seed = _number(where, "seed", data["seed"], int)
    if seed < 0:
        raise SpecError(f"{where}: seed = {seed} must be >= 0")
    stop = data.get("stop")
    stop = None if stop is None else _number(where, "stop", stop, float, positive=True)
    step = _number(where, "step", data.get("step", 1e-3), float, positive=True)
    sections = _number(where, "sections", data.get("sections", 1), int, positive=True)
    table = data["parameters"]
    if not isinstance(table, dict):
        raise SpecError(f"{where}: [parameters] must be a table of instance.variable entries")
    parameters = tuple(_parameter(where, name, entry) for name, entry in table.items())
    spec = CampaignSpec(number, tuple(controllers), samples, design, seed, parameters,
                        stop=stop, step=step, source=source, sections=sections)
    if not spec.factors:
        raise SpecError(f"{where}: [parameters] has no distribution to draw from")
    if design == "sobol" and len(spec.factors) < 2:
        raise SpecError(f"{where}: design = 'sobol' needs at least 2 drawn parameters, "
                        f"not {len(spec.factors)}")
    return spec


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and parse a spec file (SpecError naming the file on any problem)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data, str(path))


def resolve(parameter: Parameter, variables: dict) -> list:
    """The FMU variables (fmpy ScalarVariables) that ``parameter`` sets: the one named, or
    every element of a vector named without an index; [] when there is none."""
    if parameter.variable in variables:
        return [variables[parameter.variable]]
    elements, i = [], 1
    while f"{parameter.variable}[{i}]" in variables:
        elements.append(variables[f"{parameter.variable}[{i}]"])
        i += 1
    return elements


def check_against(spec: CampaignSpec, parameter: Parameter, variables: dict,
                  fmu_name: str, controller: str) -> None:
    """SpecError unless ``parameter`` names parameters of the instance's FMU whose type and
    declared min/max admit every value the entry can produce."""
    where = f"{spec.source}: parameter {parameter.name!r}"
    targets = resolve(parameter, variables)
    if not targets:
        near = sorted({n.split("[")[0] for n, v in variables.items()
                       if v.causality == "parameter"})
        raise SpecError(f"{where}: the FMU {fmu_name} (instance {parameter.instance!r}, "
                        f"controller {controller!r}) has no variable {parameter.variable!r}; "
                        f"its parameters: {', '.join(near)}")
    low, high = parameter.support()
    for var in targets:
        if var.causality != "parameter":
            raise SpecError(f"{where}: {fmu_name}.{var.name} is an {var.causality}, "
                            "not a parameter")
        if var.type == "Boolean" and (parameter.dist is not None
                                      or not isinstance(parameter.value, bool)):
            raise SpecError(f"{where}: {fmu_name}.{var.name} is Boolean: give "
                            "{ value = true } or { value = false }")
        if var.type == "Integer" and parameter.dist not in ("integers", None):
            raise SpecError(f"{where}: {fmu_name}.{var.name} is an Integer: use "
                            f"dist = \"integers\", not {parameter.dist!r}")
        if var.type == "Integer" and parameter.dist is None and (
                isinstance(parameter.value, bool) or not isinstance(parameter.value, int)):
            raise SpecError(f"{where}: {fmu_name}.{var.name} is an Integer: value = "
                            f"{parameter.value!r} must be an integer")
        if var.type != "Boolean" and isinstance(parameter.value, bool):
            raise SpecError(f"{where}: {fmu_name}.{var.name} is {var.type}, not Boolean: "
                            f"value = {str(parameter.value).lower()} must be a number")
        if var.type not in ("Real", "Integer", "Boolean"):
            raise SpecError(f"{where}: {fmu_name}.{var.name} has type {var.type}, which "
                            "campaigns cannot vary")
        if var.type == "Integer" and not INTEGER_MIN <= low <= high <= INTEGER_MAX:
            raise SpecError(f"{where}: values in [{int(low)}, {int(high)}] fall outside the "
                            f"range of an FMI Integer ({INTEGER_MIN} to {INTEGER_MAX}), "
                            f"{fmu_name}.{var.name}'s type")
        vmin = float(var.min) if var.min is not None else -math.inf
        vmax = float(var.max) if var.max is not None else math.inf
        if low < vmin or high > vmax:
            raise SpecError(f"{where}: values in [{low:g}, {high:g}] fall outside "
                            f"{fmu_name}.{var.name}'s declared range [{vmin:g}, {vmax:g}]")
