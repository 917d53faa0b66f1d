"""FMU of the adaptive passivity controller, with optional sigma modification (Eqs. 15-17, 20)."""

import numpy as np

from softarm.blocks import DEFAULTS, ControllerBlock, per_actuator
from softarm.controllers import SIGMA_TO_INITIAL, SIGMA_TO_ZERO
from softarm.controllers import AdaptivePassivityController as Law
from softarm.registry import controller


@controller("adaptive", study_parameters={"gamma": "adaptive_gamma"},
            description="adaptive passivity control (Eqs. 15-17)")
@controller("adaptive_sigma",
            study_parameters={"gamma": "sigma_gamma", "sigma": "sigma",
                              "sigma_toward_initial": "sigma_toward_initial"},
            description="adaptive passivity control with sigma modification (Eq. 20)")
class AdaptivePassivityController(ControllerBlock):
    """Adaptive passivity control: tau = M a + C v + G + Y theta_hat - K_G r, theta_hat adapted."""

    def declare_gains(self):
        self.gain("Lambda", [100.0] * 3, "1/s", "error filter gain")
        self.gain("K_G", [10.0] * 3, "N.s/m", "gain on the filtered error r")
        self.gain("gamma", [1e5] * 3, "1",
                       "adaptation gain multiplying Y^T r (the paper's Gamma^-1)")
        self.gain("sigma", [0.0] * 3, "1/s", "sigma-modification constant (0: off)")
        self.boolean_parameter("sigma_toward_initial", False,
                               "leak toward the initial estimates instead of toward 0 (paper)")
        N = self.actuators
        self.output("theta_hat", np.concatenate([per_actuator(self, DEFAULTS.K),
                                                 per_actuator(self, DEFAULTS.D)]), "1",
                    f"estimates K_hat[1..{N}] (N/m), D_hat[1..{N}] (N.s/m); start at K_hat, "
                    "D_hat", 2 * N, depends_on=["K_hat", "D_hat"])

    def gain_names(self):
        return ["Lambda", "K_G"]

    def make_controller(self):
        return Law(Lambda=self.Lambda.copy(), K_G=self.K_G.copy(), gamma=self.gamma.copy(),
                   sigma=self.sigma.copy(),
                   sigma_mode=SIGMA_TO_INITIAL if self.sigma_toward_initial else SIGMA_TO_ZERO,
                   model_params=self.model_params(), saturation=self.saturation(),
                   kernels=self.compiled_kernels())

    def compute_outputs(self):
        super().compute_outputs()
        self.theta_hat[:] = self.controller.state()
