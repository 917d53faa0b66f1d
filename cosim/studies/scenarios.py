"""The paper's four studies as systems: the one Python source of truth for every closed loop.

Each (study, controller) pair becomes a :class:`SystemSpec` with the study's parameter values
(MODEL.md, "The paper's four studies"); ``softarm export-ssp`` writes it as SSP, the master
runs it, and the stability analysis linearises the same description.

Controller names (the ``controller`` column of ``metrics.csv``):
    kinematic, pdfl, pdfl_hc (PD+FL with hysteresis compensation; study 4's ideal case, on the
    exact model with an exact-model observer), passivity, adaptive, adaptive_sigma.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from cosim.runtime.system import ComponentSpec, Connection, SystemSpec, connect, vector
from softarm.observer import gains_from_eps
from softarm.sensor import DEFAULT_SEED

CONTROLLER_FMUS = {
    "kinematic": "KinematicController",
    "pdfl": "PDFLController",
    "pdfl_hc": "PDFLController",
    "passivity": "PassivityController",
    "adaptive": "AdaptivePassivityController",
    "adaptive_sigma": "AdaptivePassivityController",
}
UNCERTAIN_K, UNCERTAIN_D = 1020.0, 77.0  # the controllers' model in studies 2 and 4 (paper)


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


STUDIES = {
    1: Study(1, "Exact model", ("kinematic", "pdfl", "passivity")),
    2: Study(2, "Parametric uncertainty", ("pdfl", "passivity", "adaptive"), uncertain=True),
    3: Study(3, "Hysteresis in the plant", ("pdfl", "pdfl_hc", "passivity", "adaptive"),
             hysteresis=True),
    4: Study(4, "Practical: hysteresis, uncertainty, noise, no velocity measurement",
             ("pdfl_hc", "pdfl", "passivity", "adaptive", "adaptive_sigma"),
             hysteresis=True, uncertain=True, observer=True, noise_std=1e-4,
             adaptive_gamma=1e3),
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
                  if c.fmu in INTEGRATING_FMUS else c for c in system.components]
    return replace(system, components=components)


def study(number: int) -> Study:
    if number not in STUDIES:
        raise ValueError(f"study {number} does not exist: choose one of {sorted(STUDIES)}")
    return STUDIES[number]


def _triple(name: str, value: float) -> dict[str, float]:
    return {n: float(value) for n in vector(name)}


def controller_parameters(s: Study, controller: str) -> dict:
    """Parameter values of the controller FMU in study ``s``."""
    ideal = controller == "pdfl_hc" and s.observer  # study 4's ideal: exact model
    params: dict = {}
    if s.uncertain and not ideal:
        params |= _triple("K_hat", UNCERTAIN_K) | _triple("D_hat", UNCERTAIN_D)
    if controller in ("pdfl", "pdfl_hc"):
        params["hysteresis_compensation"] = controller == "pdfl_hc"
    if controller == "adaptive":
        params |= _triple("gamma", s.adaptive_gamma)
    if controller == "adaptive_sigma":
        params |= _triple("gamma", s.sigma_gamma) | _triple("sigma", s.sigma)
        params["sigma_toward_initial"] = s.sigma_toward_initial
    return params


def check_controller(s: Study, controller: str) -> None:
    """ValueError naming the study and its controllers unless ``controller`` is one."""
    if controller not in s.controllers:
        raise ValueError(f"study {s.number} has no controller {controller!r}: choose one of "
                         f"{', '.join(s.controllers)}")


def system(number: int, controller: str, step: float = 1e-3, seed: int = DEFAULT_SEED,
           sigma_toward_initial: bool | None = None) -> SystemSpec:
    """The closed loop of ``controller`` in study ``number`` (instances: trajectory,
    controller, plant, and in study 4 sensor and observer). ``sigma_toward_initial``
    overrides the study's sigma-modification variant (MODEL.md)."""
    s = study(number)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed = {seed!r} must be an integer >= 0")
    if sigma_toward_initial is not None:
        s = replace(s, sigma_toward_initial=sigma_toward_initial)
    check_controller(s, controller)
    fmu = CONTROLLER_FMUS[controller]
    components = [
        ComponentSpec("trajectory", "TrajectoryGenerator"),
        ComponentSpec("controller", fmu, controller_parameters(s, controller)),
        ComponentSpec("plant", "SoftArmPlant", {"hysteresis": s.hysteresis}),
    ]
    connections: list[Connection] = []
    for signal in ("q_d", "qd_d", "qdd_d"):
        connections += connect("trajectory", signal, "controller", signal)
    connections += connect("controller", "tau", "plant", "tau")
    if fmu == "PDFLController":
        connections += connect("plant", "h", "controller", "h")
    if s.observer:
        ideal = controller == "pdfl_hc"
        g1, g2 = gains_from_eps(IDEAL_OBSERVER_EPS if ideal else OBSERVER_EPS)
        observer = {"g1": g1, "g2": g2, "use_hysteresis": ideal}
        if s.uncertain and not ideal:
            observer |= _triple("K", UNCERTAIN_K) | _triple("D", UNCERTAIN_D)
        components += [
            ComponentSpec("sensor", "Sensor", {"noise_std": s.noise_std, "seed": int(seed)}),
            ComponentSpec("observer", "HighGainObserver", observer),
        ]
        connections += connect("plant", "q", "sensor", "q")
        connections += connect("sensor", "y", "observer", "y")
        connections += connect("controller", "tau", "observer", "tau")
        connections += connect("plant", "h", "observer", "h")
        connections += connect("observer", "q_hat", "controller", "q")
        connections += connect("observer", "qd_hat", "controller", "qd")
    else:
        connections += connect("plant", "q", "controller", "q")
        connections += connect("plant", "qd", "controller", "qd")
    return SystemSpec(f"study{number}_{controller}", components, connections,
                      stop_time=s.stop_time, step=step,
                      description=f"Study {number} ({s.title}), controller {controller}")
