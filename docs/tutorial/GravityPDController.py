"""FMU of PD control with gravity and stiffness compensation (the tutorial's controller).

    tau = K_hat q + G(q) + D_hat qd_d + Kp (q_d - q) + Kd (qd_d - qd)

The model terms hold the arm where the reference is (the spring K_hat q and gravity G(q) of
the controller's own model, and the damping D_hat qd_d that the moving reference meets); the
PD terms pull the error to zero. Unlike PD + feedback linearisation it needs no inverse of M.
"""

import numpy as np

from softarm.blocks import ControllerBlock
from softarm.controllers import Controller
from softarm.registry import controller


class GravityPDLaw(Controller):
    """The plain law (no FMI): gains Kp (N/m) and Kd (N.s/m), each > 0."""

    def __init__(self, Kp, Kd, **kwargs) -> None:
        super().__init__(**kwargs)
        self.Kp, self.Kd = np.asarray(Kp, float), np.asarray(Kd, float)
        for name, gains in (("Kp", self.Kp), ("Kd", self.Kd)):
            for i, v in enumerate(gains):
                if not (np.isfinite(v) and v > 0):
                    raise ValueError(f"{name}[{i + 1}] = {v} must be a finite number > 0")

    def raw_force(self, ref, q, qd, h):
        p = self.model.params
        return (p.K * q + self.model.gravity(q) + p.D * ref.qd_d
                + self.Kp * (ref.q_d - q) + self.Kd * (ref.qd_d - qd))


@controller("gravity_pd", description="PD with gravity and stiffness compensation")
class GravityPDController(ControllerBlock):
    """PD + gravity and stiffness compensation: tau = K q + G + D qd_d + Kp e + Kd e'."""

    tau_depends_on = ("q_d[i]", "qd_d[i]", "q", "qd[i]")

    def declare_gains(self):
        self.parameter("Kp", [5e3] * 3, "N/m", "proportional gain")
        self.parameter("Kd", [20.0] * 3, "N.s/m", "derivative gain")

    def gain_names(self):
        return ["Kp[i]", "Kd[i]"]

    def make_controller(self):
        return GravityPDLaw(Kp=self.Kp.copy(), Kd=self.Kd.copy(),
                            model_params=self.model_params(), saturation=self.saturation())
