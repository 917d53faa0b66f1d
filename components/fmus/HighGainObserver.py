"""FMU of the high-gain observer of the actuator rates (paper Sec. V-A)."""

import numpy as np

from softarm.blocks import (
    declare_integration_parameters,
    declare_model_parameters,
    integrator_constants,
    model_parameters,
)
from softarm.bounds import BOUNDS
from softarm.fastpath import Plan
from softarm.fmi import BlockSlave, StepRejected, all_finite
from softarm.integrator import IntegrationError
from softarm.kinematics import inverse_kinematics
from softarm.observer import DEFAULT_EPS, SectionedObserver, gains_from_eps
from softarm.observer import HighGainObserver as Law
from softarm.parameters import INITIAL_TIP, ArmParameters
from softarm.plant import PlantStateError
from softarm.sections import SectionedArm

_P = ArmParameters()
_Q0 = inverse_kinematics(INITIAL_TIP, _P.L0, _P.r)
_G1, _G2 = gains_from_eps(DEFAULT_EPS)


class HighGainObserver(BlockSlave):
    """q_hat' = qd_hat + g1 (y - q_hat), qd_hat' = Theta0(q_hat, qd_hat, tau) + g2 (y - q_hat)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        q0 = _Q0 if self.sections == 1 else SectionedArm.uniform(self.sections).initial_q()
        zero = np.zeros(self.actuators)
        self.input("y", q0, "m", "measured actuator lengths")
        self.input("tau", zero, "N", "actuator force applied to the plant")
        self.input("h", zero, "N", "hysteresis force (used when use_hysteresis)")
        declare_model_parameters(self, whose="the observer's nominal model")
        self.parameter("g1", _G1, "1/s", "gain on y - q_hat in q_hat' (default 2/eps, eps 2 ms)",
                       bound=BOUNDS["g1"])
        self.parameter("g2", _G2, "1/s2", "gain on y - q_hat in qd_hat' (default 1/eps^2)",
                       bound=BOUNDS["g2"])
        self.boolean_parameter("use_hysteresis", False,
                               "the nominal model subtracts the input h (study 4's ideal case)")
        declare_integration_parameters(self, 1e-3, "m and m/s")
        self.parameter("q_hat0", q0, "m", "initial estimate of q")
        self.parameter("qd_hat0", zero, "m/s", "initial estimate of qd")
        self.output("q_hat", q0, "m", "estimated actuator lengths", depends_on=["q_hat0[i]"])
        self.output("qd_hat", zero, "m/s", "estimated actuator rates",
                    depends_on=["qd_hat0[i]"])
        self.observer = None

    def make_observer(self) -> Law:
        law = SectionedObserver if self.chained else Law
        return law(model_params=model_parameters(self), g1=self.g1, g2=self.g2,
                   use_hysteresis=self.use_hysteresis, max_step=self.max_step,
                   q0=self.q_hat0.copy(), qd0=self.qd_hat0.copy(), method=self.method,
                   rtol=self.rtol, atol=self.atol, kernels=self.compiled_kernels())

    def validate_parameters(self):
        self.make_observer()

    def initialize(self):
        self.observer = self.make_observer()

    def compute_outputs(self):
        N = self.actuators
        self.q_hat[:] = self.observer.x_hat[:N]
        self.qd_hat[:] = self.observer.x_hat[N:]

    def step(self, t, h):
        try:
            self.observer.advance(self.y, self.tau, h, self.h)
        except (PlantStateError, IntegrationError) as exc:
            raise StepRejected(str(exc)) from None

    def internal_state(self):
        return {"x_hat": self.observer.state(), "h_next": self.observer.h_next}

    def restore_internal_state(self, state):
        self.observer.set_state(state["x_hat"], state["h_next"])

    # per step (BlockSlave.do_step): internal_state() without the dict and fmustate's copy
    def step_snapshot(self):
        return self.observer.state(), self.observer.h_next

    def step_restore(self, snapshot):
        self.observer.set_state(*snapshot)

    def step_non_finite(self):
        values = self.observer.x_hat.tolist()
        values.append(self.observer.h_next)
        return None if all_finite(values) else super().step_non_finite()

    # the compiled step path (softarm/fastpath.py): kernel_code.observer_step and _outputs
    def fast_plan(self, kernels):
        if self.observer.kernels is None:
            return None
        return Plan(kernels.observer_step, kernels.observer_outputs, kernels.OBSERVER_FIELDS,
                    self._fast_state, self._fast_constants, self._fast_unpack)

    def _fast_state(self):
        o = self.observer
        return {"x_hat": o.x_hat, "inp": o._inputs, "h_next": [o.h_next],
                "counts": [o.steps_accepted, o.steps_rejected], "stats": np.zeros(3)}

    def _fast_constants(self):
        return integrator_constants(self.observer)

    def _fast_unpack(self, views):
        o = self.observer
        o.x_hat = views["x_hat"].copy()
        o._inputs[:] = views["inp"]
        o.h_next = float(views["h_next"][0])
        o.steps_accepted, o.steps_rejected = map(int, views["counts"].tolist())
