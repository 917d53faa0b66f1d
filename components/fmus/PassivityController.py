"""FMU of the passivity-based controller (paper Eq. 13)."""

from softarm.blocks import ControllerBlock
from softarm.controllers import PassivityController as Law
from softarm.registry import controller


@controller("passivity", description="passivity-based control (Eq. 13)")
class PassivityController(ControllerBlock):
    """Passivity control: tau = M a + C v + G + K_hat q + D_hat v - K_G r."""

    def declare_gains(self):
        self.gain("Lambda", [100.0] * 3, "1/s", "error filter gain")
        self.gain("K_G", [10.0] * 3, "N.s/m", "gain on the filtered error r")

    def gain_names(self):
        return ["Lambda", "K_G"]

    def make_controller(self):
        return Law(Lambda=self.Lambda.copy(), K_G=self.K_G.copy(),
                   model_params=self.model_params(), saturation=self.saturation(),
                   kernels=self.compiled_kernels())
