"""FMU of the soft arm plant: Lagrangian dynamics + Bouc-Wen hysteresis, stepped by a stiff
Rosenbrock-W method (ROS34PW2 under error control by default); one section, or n chained
sections in a family built for n (MODEL.md, "Arms of several sections")."""

import numpy as np

from softarm.blocks import (
    declare_integration_parameters,
    integrator_constants,
    model_parameters,
    per_actuator,
    per_section,
)
from softarm.bounds import BOUNDS
from softarm.fastpath import Plan
from softarm.fmi import BlockSlave, StepRejected
from softarm.integrator import IntegrationError
from softarm.kernels import tip_series
from softarm.kinematics import inverse_kinematics, tip_position
from softarm.parameters import INITIAL_TIP, ArmParameters
from softarm.plant import DEFAULT_MAX_STEP, PlantStateError, SectionedArmModel, SoftArmModel
from softarm.sections import SectionedArm, outside_model

_DEFAULTS = ArmParameters()
_Q0 = inverse_kinematics(INITIAL_TIP, _DEFAULTS.L0, _DEFAULTS.r)


class SoftArmPlant(BlockSlave):
    """Pneumatic soft arm: M qdd + C qd + D qd + K q + G + H = tau."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        p, b, n = _DEFAULTS, BOUNDS, self.sections
        size = None if n == 1 else n
        each = "" if n == 1 else " of each section"
        self.input("tau", np.zeros(self.actuators), "N", "actuator force (held over the step)")
        self.parameter("K", per_actuator(self, p.K), "N/m", "actuator stiffness", bound=b["K"])
        self.parameter("D", per_actuator(self, p.D), "N.s/m", "actuator damping", bound=b["D"])
        self.parameter("m", per_section(self, p.m), "kg", "mass of the section" if n == 1 else
                       "mass of each section", size, bound=b["m"])
        self.parameter("L0", per_section(self, p.L0), "m", f"nominal length{each}", size,
                       bound=b["L0"])
        self.parameter("r", per_section(self, p.r), "m",
                       f"radius of the actuators around the backbone{each}", size, bound=b["r"])
        self.parameter("Ixx", per_section(self, p.Ixx), "kg.m2",
                       f"slice inertia about x (Izz = 2 Ixx){each}; default m r^2/4 of the "
                       "defaults", size, bound=b["Ixx"])
        self.parameter("g", p.g, "m/s2", "z component of gravity (gravity acts along -z)")
        self.parameter("alpha_h", p.alpha_h[0], "N/m", "Bouc-Wen alpha")
        self.parameter("beta_h", p.beta_h[0], "1/m", "Bouc-Wen beta")
        self.parameter("gamma_h", p.gamma_h[0], "1/m", "Bouc-Wen gamma")
        self.boolean_parameter("hysteresis", True, "Bouc-Wen hysteresis force H acts")
        arm = None if n == 1 else SectionedArm.uniform(n)
        q0 = _Q0 if n == 1 else arm.initial_q()
        start = "the paper's start" if n == 1 else "the paper's start scaled to the arm's length"
        zero = np.zeros(self.actuators)
        self.parameter("q0", q0, "m", f"initial actuator lengths (default: {start})")
        self.parameter("qd0", zero, "m/s", "initial actuator rates")
        self.parameter("h0", zero, "N", "initial hysteresis forces")
        declare_integration_parameters(self, DEFAULT_MAX_STEP, "m, m/s and N")
        self.output("q", q0, "m", "actuator length changes", depends_on=["q0[i]"])
        self.output("qd", zero, "m/s", "actuator rates", depends_on=["qd0[i]"])
        self.output("h", zero, "N", "hysteresis forces", depends_on=["h0[i]"])
        self.model = SectionedArmModel(arm or SectionedArm.uniform(1)) if self.chained else \
            SoftArmModel(p)
        tip = "tip position x, y, z" if n == 1 else "position x, y, z of the tip of section n"
        self.output("tip", self.model.tip(np.concatenate([q0, zero, zero])), "m", tip,
                    depends_on=["q0", "L0", "r"])
        # q, qd and h are views into one state vector x = (q, qd, h): a step reads x with one
        # tolist() and writes it back with one assignment instead of concatenating three
        # arrays and copying three slices. BlockSlave only needs each name to be a float
        # array that is updated in place, which views are.
        self._x = np.concatenate([self.q, self.qd, self.h])
        N = self.actuators
        self.q, self.qd, self.h = self._x[0:N], self._x[N:2 * N], self._x[2 * N:3 * N]
        self._h_next = DEFAULT_MAX_STEP  # the step-size controller's proposal (s): state
        self.steps_accepted = self.steps_rejected = 0  # diagnostics (not part of the state)

    def _params(self) -> ArmParameters | SectionedArm:
        return model_parameters(self, hysteresis=self.hysteresis, alpha_h=self.alpha_h,
                                beta_h=self.beta_h, gamma_h=self.gamma_h)

    def validate_parameters(self):
        params = self._params()  # raises ValueError naming the first bad parameter
        model = SectionedArmModel if self.chained else SoftArmModel
        self.model = model(params, max_step=self.max_step, method=self.method, rtol=self.rtol,
                           atol=self.atol, kernels=self.compiled_kernels())
        if self.chained:
            outside = outside_model(params, self.q0, strict=True)
            if outside:
                raise ValueError(f"q0 = {self.q0.tolist()}: {outside}")
            return
        L = self.model.dynamics._arc(self.q0.tolist())[0]
        if not L > 0:
            raise ValueError(f"q0 = {self.q0.tolist()} gives arc length L = {L} m, must be > 0")

    def initialize(self):
        self.q[:], self.qd[:], self.h[:] = self.q0, self.qd0, self.h0
        self._h_next = self.max_step

    def compute_outputs(self):
        if self.chained:
            self.tip = self.model.tip(self._x)
        else:
            self.tip = tip_position(self.q, self.L0, self.r)  # a fresh array: no copy needed

    def step(self, t, h):
        try:  # q, qd, h at once (views of _x), only on success: nothing changed if rejected
            h_next, accepted, rejected = self.model.advance_array(self._x, self.tau, h,
                                                                  self._h_next)
        except (PlantStateError, IntegrationError) as exc:
            raise StepRejected(str(exc)) from None
        self._h_next = h_next
        self.steps_accepted += accepted
        self.steps_rejected += rejected

    def internal_state(self):
        return {"h_next": self._h_next}

    def restore_internal_state(self, state):
        self._h_next = state["h_next"]

    # per step (BlockSlave.do_step): q, qd, h are state outputs, saved by the base class;
    # the rest of the state is the step-size proposal
    def step_snapshot(self):
        return self._h_next

    def step_restore(self, snapshot):
        self._h_next = snapshot

    def step_non_finite(self):
        h_next = self._h_next
        return None if h_next - h_next == 0.0 else super().step_non_finite()

    # the compiled step path (softarm/fastpath.py): kernel_code.plant_step and plant_outputs
    def fast_plan(self, kernels):
        if self.model.kernels is None:
            return None
        return Plan(kernels.plant_step, kernels.plant_outputs, kernels.PLANT_FIELDS,
                    self._fast_state, self._fast_constants, self._fast_unpack)

    def _fast_state(self):
        return {"h_next": [self._h_next], "counts": [self.steps_accepted, self.steps_rejected],
                "stats": np.zeros(3)}

    def _fast_constants(self):
        # n sections: plant_outputs chains the sections' tips from the constants c instead
        tips = np.zeros(0) if self.chained else tip_series(self.L0, self.r)
        return {**integrator_constants(self.model), "tip_series": tips}

    def _fast_unpack(self, views):
        self._h_next = float(views["h_next"][0])
        self.steps_accepted, self.steps_rejected = map(int, views["counts"].tolist())
