"""FMU of PD + feedback linearisation, optionally with hysteresis compensation (Eqs. 11, 19)."""

from softarm.blocks import ControllerBlock
from softarm.controllers import PDFLController as Law
from softarm.registry import controller


@controller("pdfl", hysteresis_compensation=False,
            description="PD + feedback linearisation (Eq. 11)")
@controller("pdfl_hc", hysteresis_compensation=True,
            description="PD + feedback linearisation with hysteresis compensation (Eq. 19)")
class PDFLController(ControllerBlock):
    """PD + feedback linearisation: tau = M (qdd_d - Kd qd~ - Kp q~) + C qd + D qd + K q + G."""

    uses_hysteresis_input = True
    tau_depends_on = ("q_d", "qd_d", "qdd_d", "q", "qd", "h[i]")

    def declare_gains(self):
        self.gain("Kp", [1e4] * 3, "1/s2", "proportional gain (omega^2)")
        self.gain("Kd", [200.0] * 3, "1/s", "derivative gain (2 omega)")
        self.boolean_parameter("hysteresis_compensation", False,
                               "add the measured hysteresis force h to tau (Eq. 19)")

    def gain_names(self):
        return ["Kp", "Kd", "hysteresis_compensation"]

    def make_controller(self):
        return Law(Kp=self.Kp.copy(), Kd=self.Kd.copy(),
                   hysteresis_compensation=self.hysteresis_compensation,
                   model_params=self.model_params(), saturation=self.saturation(),
                   kernels=self.compiled_kernels())
