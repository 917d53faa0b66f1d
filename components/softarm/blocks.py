"""FMU adapters of the control side: thin layers that map FMI variables onto the plain laws.

Each adapter declares the block's variables (one name per signal, used unchanged in the
SSP connections, the result columns and the plots) and forwards to ``controllers``,
``observer``, ``trajectory`` or ``sensor``. The FMU scripts in components/fmus subclass
these and only say which law they are.
"""

from __future__ import annotations

import numpy as np

from .bounds import BOUNDS
from .controllers import Controller, Reference, Saturation
from .fastpath import Plan
from .fmi import BlockSlave, all_finite
from .integrator import DEFAULT_ATOL, DEFAULT_RTOL, METHOD_ROS34PW2, METHODS
from .parameters import ArmParameters
from .sections import SectionedArm, outside_model

DEFAULTS = ArmParameters()


def per_section(block: BlockSlave, value: float):
    """A per-section default: the number for one section, one per section (``L0[k]``)
    for n > 1."""
    return value if block.sections == 1 else np.full(block.sections, float(value))


def per_actuator(block: BlockSlave, values) -> np.ndarray:
    """A per-actuator default given for one section's three actuators, repeated for every
    section (3n values)."""
    return np.tile(np.asarray(values, float), block.sections)


def declare_model_parameters(block: BlockSlave, prefix: str = "", stiffness_name="K",
                             damping_name="D", whose="the controller's model") -> None:
    """The arm parameters of a block's own model (defaults: the plant's, i.e. the paper's):
    per actuator (K, D: 3n values), per section (m, L0, r, Ixx: a number for one section,
    ``m[1..n]`` for n) and the arm's gravity."""
    p, b = DEFAULTS, BOUNDS
    each = "" if block.sections == 1 else "each section of "
    n = None if block.sections == 1 else block.sections  # per-section vectors give their size
    block.parameter(stiffness_name, per_actuator(block, p.K), "N/m", f"stiffness of {whose}",
                    bound=b["K"])
    block.parameter(damping_name, per_actuator(block, p.D), "N.s/m", f"damping of {whose}",
                    bound=b["D"])
    block.parameter("m", per_section(block, p.m), "kg", f"mass of {each}{whose}", n,
                    bound=b["m"])
    block.parameter("L0", per_section(block, p.L0), "m", f"nominal length of {each}{whose}",
                    n, bound=b["L0"])
    block.parameter("r", per_section(block, p.r), "m", f"actuator radius of {each}{whose}",
                    n, bound=b["r"])
    block.parameter("Ixx", per_section(block, p.Ixx), "kg.m2",
                    f"slice inertia of {each}{whose}", n, bound=b["Ixx"])
    block.parameter("g", p.g, "m/s2", f"z component of gravity in {whose}")


def declare_integration_parameters(block: BlockSlave, max_step: float, state_units: str
                                   ) -> None:
    """``method``, ``rtol``, ``atol`` and ``max_step`` of a block that integrates a stiff
    state (the plant, the observer): see ``softarm.integrator``."""
    block.integer_parameter("method", METHOD_ROS34PW2, "integrator: " + "; ".join(
        f"{k} = {v}" for k, v in METHODS.items()), bound=BOUNDS["method"])
    block.parameter("rtol", DEFAULT_RTOL, "1",
                    "relative tolerance of each internal step's local error (ROS34PW2)",
                    bound=BOUNDS["rtol"])
    block.parameter("atol", DEFAULT_ATOL, "",
                    f"absolute tolerance of each internal step's local error, in each state's "
                    f"own unit ({state_units}) (ROS34PW2)", bound=BOUNDS["atol"])
    block.parameter("max_step", max_step, "s",
                    "largest internal step (ROS34PW2: a cap; ROS2: the fixed substep)",
                    bound=BOUNDS["max_step"])
    block.default_experiment.tolerance = DEFAULT_RTOL  # the hosts' default: the FMU's own


def integrator_constants(model) -> dict:
    """The step path's constant fields of a block that integrates with the kernels (the
    plant's SoftArmModel, the observer): settings = (rtol, atol, max_step, method) and the
    kernels' c, series and tab (kernel_code's PLANT_FIELDS, OBSERVER_FIELDS)."""
    max_step, method, c, series, tab = model._args
    return {"settings": [model.rtol, model.atol, max_step, method], "c": c, "series": series,
            "tab": tab}


def model_parameters(block: BlockSlave, stiffness_name="K", damping_name="D",
                     hysteresis: bool = False, **bouc_wen) -> ArmParameters | SectionedArm:
    """The arm of a block's declared model parameters (ValueError names bad ones):
    ArmParameters for one section, a SectionedArm for n; ``bouc_wen``: alpha_h, beta_h,
    gamma_h (per actuator) when the model has hysteresis."""
    K, D = getattr(block, stiffness_name), getattr(block, damping_name)
    n = block.sections
    if not block.chained:
        return ArmParameters(m=block.m, L0=block.L0, r=block.r, Ixx=block.Ixx, g=block.g,
                             K=K.copy(), D=D.copy(), hysteresis=hysteresis, **bouc_wen)

    def section(name: str, k: int) -> float:
        return float(np.atleast_1d(getattr(block, name))[k])

    return SectionedArm(tuple(
        ArmParameters(m=section("m", k), L0=section("L0", k), r=section("r", k),
                      Ixx=section("Ixx", k), g=block.g, K=K[3 * k:3 * k + 3].copy(),
                      D=D[3 * k:3 * k + 3].copy(), hysteresis=hysteresis,
                      **{name: np.broadcast_to(value, (3 * n,))[3 * k:3 * k + 3]
                         for name, value in bouc_wen.items()})
        for k in range(n)))


class ControllerBlock(BlockSlave):
    """Shared interface of the controller FMUs (issue contract):

    inputs   q_d[i], qd_d[i], qdd_d[i] (reference, m, m/s, m/s^2), q[i], qd[i] (measured or
             estimated, m, m/s) and, for laws that use it, h[i] (N)
    output   tau[i] (N), saturated to [tau_min[i], tau_max[i]], computed from the inputs at the
             same instant (direct feedthrough, declared in ModelStructure)
    params   the controller's model K_hat[i], D_hat[i], m, L0, r, Ixx, g; saturation; gains
    """

    #: the inputs each tau[i] depends on, as BlockSlave depends_on specs
    tau_depends_on: tuple[str, ...] = ("q_d", "qd_d", "qdd_d", "q", "qd")
    uses_hysteresis_input = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        q0 = np.zeros(self.actuators)
        self.input("q_d", q0, "m", "desired actuator lengths")
        self.input("qd_d", q0, "m/s", "desired actuator rates")
        self.input("qdd_d", q0, "m/s2", "desired actuator accelerations")
        self.input("q", q0, "m", "measured or estimated actuator lengths")
        self.input("qd", q0, "m/s", "measured or estimated actuator rates")
        if self.uses_hysteresis_input:
            self.input("h", q0, "N", "hysteresis force (for hysteresis compensation)")
        declare_model_parameters(self, stiffness_name="K_hat", damping_name="D_hat")
        sat = Saturation(actuators=self.actuators)
        self.parameter("tau_min", sat.tau_min, "N",
                       "lower force bound (actuators push only); tunable", tunable=True)
        self.parameter("tau_max", sat.tau_max, "N", "upper force bound; tunable", tunable=True)
        self.declare_gains()
        self.output("tau", np.zeros(self.actuators), "N", "actuator force command",
                    depends_on=[*self.tau_depends_on, "K_hat", "D_hat", "m", "L0", "r", "Ixx",
                                "g", "tau_min[i]", "tau_max[i]", *self.gain_names()])
        self.controller: Controller | None = None
        self._reference: Reference | None = None  # see reference()

    # -- what each law adds ------------------------------------------------------------
    def declare_gains(self) -> None:
        """Declare the law's parameters (gains: ``self.gain(...)``) and extra outputs."""
        raise NotImplementedError

    def gain(self, name: str, value, unit: str, description: str) -> None:
        """A tunable gain per actuator with its range from ``softarm.bounds``."""
        self.parameter(name, value, unit, description + "; tunable", tunable=True,
                       bound=BOUNDS[name])

    # A controller is written for one section's three actuators: in a family for n
    # sections, each of its Real variables declared with three values and no size (gains,
    # limits, an extra per-actuator signal) has them per actuator, repeated for every
    # section. A declaration that gives its size keeps it (the per-section m[1..n]).
    def parameter(self, name, value, unit="", description="", size=None, *, tunable=False,
                  bound=None):
        super().parameter(name, self._per_actuator(value, size), unit, description, size,
                          tunable=tunable, bound=bound)

    def input(self, name, value, unit="", description="", size=None):
        super().input(name, self._per_actuator(value, size), unit, description, size)

    def output(self, name, value, unit="", description="", size=None, depends_on=None):
        super().output(name, self._per_actuator(value, size), unit, description, size,
                       depends_on)

    def _per_actuator(self, value, size):
        if self.sections > 1 and size is None and np.ndim(value) == 1 and len(value) == 3:
            return per_actuator(self, value)
        return value

    def gain_names(self) -> list[str]:
        raise NotImplementedError

    def make_controller(self) -> Controller:
        raise NotImplementedError

    # -- shared plumbing ---------------------------------------------------------------
    def model_params(self) -> ArmParameters | SectionedArm:
        return model_parameters(self, "K_hat", "D_hat")

    def saturation(self) -> Saturation:
        return Saturation(tau_min=self.tau_min.copy(), tau_max=self.tau_max.copy(),
                          actuators=self.actuators)

    def validate_parameters(self):
        self.make_controller()  # raises ValueError naming the first bad value

    def initialize(self):
        self.controller = self.make_controller()

    def tune(self):
        # new gains or limits from this communication point on; the adaptive estimates
        # (the law's state) carry over
        state = self.controller.state()
        self.controller = self.make_controller()
        self.controller.set_state(state)

    def reference(self) -> Reference:
        # twice per step (force, advance): the Reference holds the input arrays themselves,
        # which set* updates in place, so the one built for them stays valid until an input
        # is rebound (then a new one is built)
        ref = self._reference
        if (ref is None or ref.q_d is not self.q_d or ref.qd_d is not self.qd_d
                or ref.qdd_d is not self.qdd_d):
            ref = self._reference = Reference(self.q_d, self.qd_d, self.qdd_d)
        return ref

    def hysteresis_input(self):
        return self.h if self.uses_hysteresis_input else None

    def compute_outputs(self):
        try:
            self.tau[:] = self.controller.force(self.reference(), self.q, self.qd,
                                                self.hysteresis_input())
        except ValueError as exc:
            raise self._named(exc) from None

    def step(self, t, h):
        try:
            self.controller.advance(self.reference(), self.q, self.qd, h,
                                    self.hysteresis_input())
        except ValueError as exc:
            raise self._named(exc) from None

    def _named(self, exc: ValueError) -> ValueError:
        """``exc`` naming the input q when q is outside the law's model (the chain's refusal
        names the section only: "section 2: arc length L = -0.05 m must be > 0"; the
        one-section model's the arc length only)."""
        arm = getattr(self.controller.model, "arm", None)
        if not isinstance(arm, SectionedArm):  # one section: the model's only refusal is L
            return ValueError(f"q = {self.q.tolist()}: {exc}")
        why = outside_model(arm, self.q, strict=True)
        return ValueError(f"q = {self.q.tolist()}: {why}") if why else exc

    def internal_state(self):
        return {"controller": self.controller.state()}

    def restore_internal_state(self, state):
        self.controller.set_state(state["controller"])

    # per step (BlockSlave.do_step): the law's state array without the dict and fmustate
    def step_snapshot(self):
        return self.controller.state()  # a copy

    def step_restore(self, snapshot):
        self.controller.set_state(snapshot)

    # the compiled step path (softarm/fastpath.py): the law's C callbacks (step_kernels);
    # a field the callbacks read that this block does not declare (no h input, no
    # theta_hat output) is an empty or zero constant
    def fast_plan(self, kernels):
        law = self.controller
        spec = law.step_kernels(kernels) if law.kernels is not None else None
        if spec is None:
            return None
        step, outputs, order = spec
        return Plan(step, outputs, order, self._fast_state, self._fast_constants,
                    self._fast_unpack)

    def _fast_state(self):
        return {"theta": self.controller.state()}

    def _fast_constants(self):
        constants = self.controller.kernel_constants()
        if "h" not in self._attrs:
            constants["h"] = np.zeros(self.actuators)
        if "theta_hat" not in self._attrs:
            constants["theta_hat"] = np.zeros(0)
        return constants

    def _fast_unpack(self, views):
        if "theta" in views:
            self.controller.set_state(views["theta"])

    def step_non_finite(self):
        state = self.controller.state()
        return None if all_finite(state.tolist()) else super().step_non_finite()


__all__ = ["ControllerBlock", "declare_model_parameters", "model_parameters", "DEFAULTS",
           "integrator_constants", "per_section", "per_actuator"]
