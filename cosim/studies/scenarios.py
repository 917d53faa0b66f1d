"""The paper's four studies as systems: the one Python source of truth for every closed loop.

Each (study, controller) pair becomes a :class:`SystemSpec` with the study's parameter values
(MODEL.md, "The paper's four studies"); ``softarm export-ssp`` writes it as SSP, the master
runs it, and the stability analysis linearises the same description.

Controllers are registered by their FMU scripts (``@softarm.registry.controller``; see
:mod:`cosim.runtime.registry`): a study runs any registered controller. The built-in names
(the ``controller`` column of ``metrics.csv``): kinematic, pdfl, pdfl_hc (PD+FL with
hysteresis compensation; study 4's ideal case, on the exact model with an exact-model
observer), passivity, adaptive, adaptive_sigma.

The controller's inputs are wired from the FMU's declared inputs by signal name: ``q_d``,
``qd_d``, ``qdd_d``, ``tip_d``, ... from the trajectory's outputs, ``q``, ``qd``, ``h``, ``tip``
from the plant's (in study 4 ``q`` and ``qd`` are the observer's estimates ``q_hat``,
``qd_hat``); an input that matches no signal stays unconnected and
:func:`unconnected_inputs` reports it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

from cosim.runtime import registry
from cosim.runtime.build import check_sections, family_name
from cosim.runtime.master import INTEGER_MAX
from cosim.runtime.system import ComponentSpec, Connection, SystemSpec, connect, vector
from softarm.observer import gains_from_eps
from softarm.sensor import DEFAULT_SEED

UNCERTAIN_K, UNCERTAIN_D = 1020.0, 77.0  # the controllers' model in studies 2 and 4 (paper)
_INDEXED = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\[(\d+)\]$")


@dataclass(frozen=True)
class Study:
    """Configuration of one of the paper's studies."""

    number: int
    title: str
    controllers: tuple[str, ...]
    hysteresis: bool = False  # Bouc-Wen in the plant
    uncertain: bool = False  # controllers' (and observer's) model K = 1020, D = 77
    observer: bool = False  # noisy q, no qd: high-gain observer in the loop
    noise_std: float = 0.0  # m
    adaptive_gamma: float = 1e5
    sigma_gamma: float = 1e6
    sigma: float = 1e3
    sigma_toward_initial: bool = False
    stop_time: float = 10.0
    #: controllers run on the exact model (with an exact-model observer): study 4's ideal case
    exact_model: tuple[str, ...] = ()


STUDIES = {
    1: Study(1, "Exact model", ("kinematic", "pdfl", "passivity")),
    2: Study(2, "Parametric uncertainty", ("pdfl", "passivity", "adaptive"), uncertain=True),
    3: Study(3, "Hysteresis in the plant", ("pdfl", "pdfl_hc", "passivity", "adaptive"),
             hysteresis=True),
    4: Study(4, "Practical: hysteresis, uncertainty, noise, no velocity measurement",
             ("pdfl_hc", "pdfl", "passivity", "adaptive", "adaptive_sigma"),
             hysteresis=True, uncertain=True, observer=True, noise_std=1e-4,
             adaptive_gamma=1e3, exact_model=("pdfl_hc",)),
}

#: Observer eps (s): on the uncertain model, and for the exact model of study 4's ideal case.
OBSERVER_EPS, IDEAL_OBSERVER_EPS = 2e-3, 10e-3


#: The FMUs that integrate a stiff state and take the integration parameters (method, rtol,
#: atol, max_step; see softarm.integrator).
INTEGRATING_FMUS = ("SoftArmPlant", "HighGainObserver")


def with_integration(system: SystemSpec, **settings: float | int) -> SystemSpec:
    """A copy of ``system`` whose plant and observer take the integration ``settings``
    (e.g. ``rtol=1e-7, atol=1e-10``, or ``method=2`` for fixed ROS2 substeps)."""
    unknown = set(settings) - {"method", "rtol", "atol", "max_step"}
    if unknown:
        raise ValueError(f"unknown integration settings {sorted(unknown)}: use method, rtol, "
                         "atol, max_step")
    components = [replace(c, parameters=c.parameters | settings)
                  if registry.block_name(c.fmu) in INTEGRATING_FMUS else c
                  for c in system.components]
    return replace(system, components=components)


def study(number: int) -> Study:
    if number not in STUDIES:
        raise ValueError(f"study {number} does not exist: choose one of {sorted(STUDIES)}")
    return STUDIES[number]


def _triple(name: str, value: float, size: int = 3) -> dict[str, float]:
    """Every element of a per-actuator vector (``size`` = 3n of them) set to ``value``."""
    return {n: float(value) for n in vector(name, size)}


def variables(model: str, causality: str) -> list[str]:
    """FMI names of the FMU ``model``'s variables of ``causality`` (its class's declaration)."""
    cls = registry.slave_class(model)
    try:
        slave = cls(instance_name="declaration")
    except Exception as exc:  # a user's FMU class that fails to declare its variables
        raise ValueError(f"the FMU class {model} cannot be instantiated: "
                         f"{type(exc).__name__}: {exc}") from exc
    return [v.name for v in slave.vars.values()
            if v.causality is not None and v.causality.name == causality]


def _expand(values: dict, declared: list[str], where: str) -> dict:
    """FMI parameter values: a vector's base name (``gamma``) sets each element."""
    out: dict = {}
    for name, value in values.items():
        elements = [n for n in declared if n == name or n.startswith(f"{name}[")]
        if not elements:
            raise ValueError(f"{where}: the FMU has no parameter {name!r}")
        out |= {n: value for n in elements}
    return out


def controller_parameters(s: Study, controller: str, sections: int = 1) -> dict:
    """Parameter values of the controller FMU in study ``s`` for an arm of ``sections``: the
    study's model of the arm (``K_hat``, ``D_hat`` when uncertain, where the FMU declares
    them), the registration's fixed values and the study's values of its
    ``study_parameters``."""
    entry = registry.controller(controller)
    declared = variables(family_name(entry.model, sections), "parameter")
    where = f"controller {controller!r} ({entry.script.name})"
    params: dict = {}
    N = 3 * sections
    if s.uncertain and controller not in s.exact_model:
        params |= {n: v for n, v in (_triple("K_hat", UNCERTAIN_K, N)
                                     | _triple("D_hat", UNCERTAIN_D, N)).items()
                   if n in declared}
    params |= _expand(dict(entry.variant.parameters), declared, where)
    for name, attribute in entry.variant.study_parameters.items():
        if not hasattr(s, attribute):
            raise ValueError(f"{where}: study_parameters {name!r} names {attribute!r}, which is"
                             " not a study setting")
        params |= _expand({name: getattr(s, attribute)}, declared, where)
    return params


def builtin_controllers() -> set[str]:
    """The controllers that some study of the paper compares."""
    return {c for st in STUDIES.values() for c in st.controllers}


def study_controllers(s: Study) -> list[str]:
    """The controllers study ``s`` runs: its own (the paper's comparison), then every
    registered controller that no study of the paper uses (users' controllers)."""
    builtin = builtin_controllers()
    return [*s.controllers, *[c for c in registry.controllers() if c not in builtin]]


def check_controller(s: Study, controller: str) -> None:
    """ValueError naming the study and its controllers unless ``controller`` is one."""
    choices = study_controllers(s)
    if controller not in choices:
        raise ValueError(f"study {s.number} has no controller {controller!r}: choose one of "
                         f"{', '.join(choices)}")


def _split(name: str) -> tuple[str, str]:
    """(base, index suffix) of an FMI name: ``q[2] -> ("q", "[2]")``, scalars ``("x", "")``."""
    m = _INDEXED.match(name)
    return (m.group(1), f"[{m.group(2)}]") if m else (name, "")


def wire_inputs(target: str, inputs: list[str],
                sources: dict[str, tuple[str, str, list[str]]]) -> list[Connection]:
    """Connections driving ``target``'s ``inputs`` by signal name: ``sources`` maps a signal
    (base name) to (instance, its variable's base name, that instance's outputs)."""
    connections = []
    for name in inputs:
        base, index = _split(name)
        if base in sources:
            instance, variable, outputs = sources[base]
            if variable + index in outputs:
                connections.append(Connection(instance, variable + index, target, name))
    return connections


def unconnected_inputs(system: SystemSpec) -> list[str]:
    """One line per component naming its declared inputs that no connection drives (they
    keep their start values)."""
    driven = {(c.target, c.input) for c in system.connections}
    lines = []
    for comp in system.components:
        model = registry.model_name(comp.fmu)
        loose = [n for n in variables(model, "input")
                 if (comp.name, n) not in driven and n not in comp.parameters]
        if loose:
            lines.append(f"{system.name}: inputs of {comp.name} ({model}) not connected, they "
                         f"keep their start values: {', '.join(loose)}")
    return lines


def check_seed(seed: int) -> None:
    """ValueError unless ``seed`` is a noise seed: an integer from 0 to 2**31 - 1 (the
    Sensor's ``seed`` is an FMI Integer)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= INTEGER_MAX:
        raise ValueError(f"seed = {seed!r} must be an integer from 0 to {INTEGER_MAX}")


def noise_seeded(system: SystemSpec) -> bool:
    """Whether ``system``'s results depend on the noise seed: some component takes a
    ``seed`` parameter with a non-zero ``noise_std`` (in the paper's studies, study 4's
    sensor). Read from the loop's parameters, not from the study's number, so a loop of
    another shape (more sections, wider signals) answers for itself."""
    return any("seed" in c.parameters and c.parameters.get("noise_std", 1.0) != 0
               for c in system.components)


def system(number: int, controller: str, step: float = 1e-3, seed: int = DEFAULT_SEED,
           sigma_toward_initial: bool | None = None, sections: int = 1) -> SystemSpec:
    """The closed loop of ``controller`` in study ``number`` (instances: trajectory,
    controller, plant, and in study 4 sensor and observer), for an arm of ``sections``
    sections (the FMU family ``<Name>_<n>s``; MODEL.md: the same study settings per
    actuator, the task scaled to the arm). ``sigma_toward_initial`` overrides the study's
    sigma-modification variant (MODEL.md); ``seed`` is the start value of the sensor's
    ``seed`` (the loops with noise; :func:`noise_seeded`)."""
    s = study(number)
    check_seed(seed)
    sections = check_sections(sections)
    if sigma_toward_initial is not None:
        s = replace(s, sigma_toward_initial=sigma_toward_initial)
    check_controller(s, controller)
    N = 3 * sections

    def model(block: str) -> str:
        return family_name(block, sections)

    fmu = model(registry.controller(controller).model)
    components = [
        ComponentSpec("trajectory", model("TrajectoryGenerator")),
        ComponentSpec("controller", fmu, controller_parameters(s, controller, sections)),
        ComponentSpec("plant", model("SoftArmPlant"), {"hysteresis": s.hysteresis}),
    ]
    if f"tau[{N}]" not in variables(fmu, "output"):
        raise ValueError(f"controller {controller!r}: the FMU {fmu} declares no output "
                         f"tau[1..{N}] (the plant's actuator forces)")
    connections = connect("controller", "tau", "plant", "tau", N)
    trajectory, plant = (variables(model(m), "output")
                         for m in ("TrajectoryGenerator", "SoftArmPlant"))
    # the signals a controller may take, by name: the reference and the plant's outputs
    sources = {_split(n)[0]: ("trajectory", _split(n)[0], trajectory) for n in trajectory}
    sources |= {_split(n)[0]: ("plant", _split(n)[0], plant) for n in plant}
    if s.observer:
        exact = controller in s.exact_model
        g1, g2 = gains_from_eps(IDEAL_OBSERVER_EPS if exact else OBSERVER_EPS)
        observer = {"g1": g1, "g2": g2, "use_hysteresis": exact}
        if s.uncertain and not exact:
            observer |= _triple("K", UNCERTAIN_K, N) | _triple("D", UNCERTAIN_D, N)
        components += [
            ComponentSpec("sensor", model("Sensor"), {"noise_std": s.noise_std,
                                                      "seed": int(seed)}),
            ComponentSpec("observer", model("HighGainObserver"), observer),
        ]
        connections += connect("plant", "q", "sensor", "q", N)
        connections += connect("sensor", "y", "observer", "y", N)
        connections += connect("controller", "tau", "observer", "tau", N)
        connections += connect("plant", "h", "observer", "h", N)
        # no velocity measurement: the controller sees the observer's estimates
        estimates = variables(model("HighGainObserver"), "output")
        sources |= {"q": ("observer", "q_hat", estimates), "qd": ("observer", "qd_hat", estimates)}
    connections += wire_inputs("controller", variables(fmu, "input"), sources)
    arm = "" if sections == 1 else f"_{sections}s"
    described = "" if sections == 1 else f", an arm of {sections} sections"
    return SystemSpec(f"study{number}_{controller}{arm}", components, connections,
                      stop_time=s.stop_time, step=step,
                      description=f"Study {number} ({s.title}), controller {controller}"
                                  f"{described}")
