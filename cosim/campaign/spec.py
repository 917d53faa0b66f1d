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
    "plant.m"    = { dist = "normal", mean = 0.13, std = 0.01 }
    "plant.K[2]" = { dist = "truncnormal", mean = 1700.0, std = 300.0, low = 1000.0, high = 2400.0 }
    "plant.D[1]" = { dist = "lognormal", mu = 4.7, sigma = 0.2 }   # exp(N(mu, sigma^2))
    "sensor.seed" = { dist = "integers", low = 0, high = 1000000 }   # high excluded (numpy)
    "plant.D"    = { dist = "uniform", low = 66.0, high = 154.0 }    # D[1], D[2], D[3]: one factor
    "plant.hysteresis" = { value = true }                            # a fixed override

The distributions are SciPy's (``scipy.stats``):

    uniform      low, high               uniform(loc=low, scale=high - low)
    normal       mean, std               norm(loc=mean, scale=std)
    truncnormal  mean, std, low, high    truncnorm((low - mean)/std, (high - mean)/std,
                                         loc=mean, scale=std): the normal(mean, std) cut to
                                         [low, high] (mean and std are the uncut normal's)
    lognormal    mu, sigma               lognorm(s=sigma, scale=exp(mu)): exp(mu + sigma Z),
                                         Z standard normal (mu, sigma: ln X's mean and std;
                                         the median is exp(mu))
    integers     low, high               low <= k < high, each equally likely (numpy's)

A name without an index that the FMU declares as a vector (``plant.D`` for ``D[1..3]``) is ONE
factor that sets every element to the same drawn value. With ``sections = n`` the loop is the
study's for an arm of n sections (``scenarios.system(..., sections=n)``) and names are the
family's variables: ``plant.K`` is all 3n stiffnesses, ``plant.m[2]`` the second section's mass,
``plant.m`` every section's. ``{ value = x }`` fixes a parameter for
every run (not a factor). Every problem is a :class:`SpecError` with a one-line message naming
the key and the spec file.

A distribution is accepted when the probability that one draw falls outside the declared
min/max of the variables it sets is at most :data:`OUTSIDE_PROBABILITY_MAX` (1e-9): the
textbook ``normal(0.13, 0.01)`` for a mass that must be > 0 puts 1e-38 outside. A draw that
still falls outside is not run: its row is a failed run naming the value and the range
(:func:`outside_range`).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

from cosim.runtime.build import MAX_SECTIONS
from cosim.runtime.master import INTEGER_MAX, INTEGER_MIN

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DESIGNS = ("monte-carlo", "latin-hypercube", "sobol")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "truncnormal": ("mean", "std", "low", "high"), "lognormal": ("mu", "sigma"),
                 "integers": ("low", "high")}
#: the largest probability that a draw falls outside a variable's declared range for which a
#: distribution is accepted (such a draw is then a failed run, not a refused spec)
OUTSIDE_PROBABILITY_MAX = 1e-9
TOP_KEYS = {"study", "sections", "controllers", "stop", "step", "samples", "design", "seed",
            "parameters"}


class SpecError(ValueError):
    """A one-line message naming the offending key, its value and the spec file."""


@dataclass(frozen=True)
class Parameter:
    """One ``[parameters]`` entry: a distribution (a factor of the design) or a fixed value."""

    name: str  # instance.variable as written in the spec (also the runs.parquet column)
    dist: str | None = None  # None: fixed ``value``
    args: tuple[float, ...] = ()  # the values of DISTRIBUTIONS[dist]'s keys, in that order
    value: float | int | bool | None = None

    @property
    def instance(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def variable(self) -> str:
        return self.name.split(".", 1)[1]

    def describe(self) -> str:
        """``normal(mean=0.13, std=0.01)``, ``value 2.0``: the entry as the spec gives it."""
        if self.dist is None:
            return f"value {self.value!r}"
        keys = DISTRIBUTIONS[self.dist]
        return f"{self.dist}(" + ", ".join(f"{k}={v:g}" for k, v in zip(keys, self.args)) + ")"

    def frozen(self):
        """The scipy.stats distribution of a continuous entry (None for integers, values)."""
        from scipy import stats

        if self.dist == "uniform":
            low, high = self.args
            return stats.uniform(loc=low, scale=high - low)
        if self.dist == "normal":
            mean, std = self.args
            return stats.norm(loc=mean, scale=std)
        if self.dist == "truncnormal":
            mean, std, low, high = self.args
            return stats.truncnorm((low - mean) / std, (high - mean) / std, loc=mean, scale=std)
        if self.dist == "lognormal":
            mu, sigma = self.args
            return stats.lognorm(s=sigma, scale=math.exp(mu))
        return None

    def outside_probability(self, low: float, high: float) -> float:
        """The probability that one draw of the entry falls outside [low, high]."""
        if self.dist is None:
            return 0.0 if low <= self.value <= high else 1.0
        if self.dist == "integers":
            a, b = self.args  # a <= k < b
            first = a if low <= a else math.ceil(low)
            last = b - 1 if high >= b - 1 else math.floor(high)
            return 1.0 - max(0, last - first + 1) / (b - a)
        if self.dist == "uniform":  # exact, also far out in a tail
            a, b = self.args
            return 1.0 - max(0.0, min(b, high) - max(a, low)) / (b - a)
        dist = self.frozen()
        return float(dist.cdf(low) + dist.sf(high)) if low <= high else 1.0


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
    args = {n: _number(where, f"{key}.{n}", entry[n], kind) for n in names}
    for spread in ("std", "sigma"):
        if spread in args and not args[spread] > 0:
            raise SpecError(f"{where}: {key}.{spread} = {args[spread]!r} must be > 0")
    if "low" in args and not args["high"] > args["low"]:
        raise SpecError(f"{where}: {key}.high = {args['high']!r} must be > low = "
                        f"{args['low']!r}")
    return Parameter(name, dist=dist, args=tuple(args[n] for n in names))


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
    if sections > MAX_SECTIONS:
        raise SpecError(f"{where}: sections = {sections} must be <= {MAX_SECTIONS}")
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


def declared_range(var) -> tuple[float, float]:
    """(min, max) an fmpy ScalarVariable declares, -inf/inf where it declares none."""
    return (float(var.min) if var.min is not None else -math.inf,
            float(var.max) if var.max is not None else math.inf)


def check_against(spec: CampaignSpec, parameter: Parameter, variables: dict,
                  fmu_name: str, controller: str) -> None:
    """SpecError unless ``parameter`` names parameters of the instance's FMU whose type
    admits the entry and whose declared min/max hold a draw but with a probability of at
    most :data:`OUTSIDE_PROBABILITY_MAX`."""
    where = f"{spec.source}: parameter {parameter.name!r}"
    targets = resolve(parameter, variables)
    if not targets:
        near = sorted({n.split("[")[0] for n, v in variables.items()
                       if v.causality == "parameter"})
        raise SpecError(f"{where}: the FMU {fmu_name} (instance {parameter.instance!r}, "
                        f"controller {controller!r}) has no variable {parameter.variable!r}; "
                        f"its parameters: {', '.join(near)}")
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
        if var.type == "Integer":  # the values an FMI Integer can carry at all
            low, high = ((parameter.value, parameter.value) if parameter.dist is None
                         else (parameter.args[0], parameter.args[1] - 1))
            if not INTEGER_MIN <= low <= high <= INTEGER_MAX:
                raise SpecError(f"{where}: values in [{int(low)}, {int(high)}] fall outside "
                                f"the range of an FMI Integer ({INTEGER_MIN} to "
                                f"{INTEGER_MAX}), {fmu_name}.{var.name}'s type")
        vmin, vmax = declared_range(var)
        if parameter.dist is None and not vmin <= parameter.value <= vmax:
            raise SpecError(f"{where}: value = {parameter.value!r} is outside "
                            f"{fmu_name}.{var.name}'s declared range [{vmin:g}, {vmax:g}]")
        p = parameter.outside_probability(vmin, vmax)
        if p > OUTSIDE_PROBABILITY_MAX:
            raise SpecError(f"{where}: a draw of {parameter.describe()} falls outside "
                            f"{fmu_name}.{var.name}'s declared range [{vmin:g}, {vmax:g}] with "
                            f"probability {p:.3g}, above the {OUTSIDE_PROBABILITY_MAX:g} a "
                            "campaign accepts")


def outside_range(values: dict, limits: dict[str, list[tuple[str, float, float]]]
                  ) -> str | None:
    """Why a draw is not run, or None: the first drawn value outside a declared range.
    ``limits[name]``: (``FMU.variable``, min, max) of each variable the spec name sets."""
    for name, value in values.items():
        for variable, vmin, vmax in limits.get(name, ()):
            if not vmin <= value <= vmax:
                return (f"{name} = {value!r} is outside {variable}'s declared range "
                        f"[{vmin:g}, {vmax:g}]: not run")
    return None
