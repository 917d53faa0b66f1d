"""FMU of the kinematic controller tau = K_kin (q_d - q) (paper Eq. 10)."""

from softarm.blocks import ControllerBlock
from softarm.controllers import KinematicController as Law
from softarm.registry import controller


@controller("kinematic", description="kinematic control (Eq. 10)")
class KinematicController(ControllerBlock):
    """Kinematic control: tau = K_kin (q_d - q), saturated."""

    tau_depends_on = ("q_d[i]", "q[i]")

    def declare_gains(self):
        self.gain("K_kin", [1e5] * 3, "N/m",
                       "proportional gain (MODEL.md default 1e5: static error below 2 %)")

    def gain_names(self):
        return ["K_kin[i]"]

    def make_controller(self):
        return Law(K_kin=self.K_kin.copy(), model_params=self.model_params(),
                   saturation=self.saturation(), kernels=self.compiled_kernels())
