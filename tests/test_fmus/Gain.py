"""Test FMU of the BlockSlave infrastructure (built by the tests, never into the user's fmus/)."""

import numpy as np

from softarm.fmi import BlockSlave, StepRejected


class Gain(BlockSlave):
    """Vector gain y = k*u with direct feedthrough, plus the state integral = int u dt."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.parameter("k", 2.0, "1", "gain, must be > 0")
        self.parameter("u_max", 1e3, "m", "steps with |u| > u_max are rejected (fmi2Discard)")
        self.parameter("h_max", 1e3, "s", "steps longer than h_max are rejected (fmi2Discard)")
        self.parameter("noise", 0.0, "m/s", "std. dev. of white noise added to u when integrating")
        self.integer_parameter("seed", 0, "seed of the noise generator")
        self.boolean_parameter("hold", False, "freeze the integral")
        self.input("u", np.zeros(3), "m", "input signal")
        self.output("y", np.zeros(3), "m", "k*u", depends_on=["u[i]", "k"])
        self.parameter("integral0", np.zeros(3), "m.s", "initial value of the integral")
        self.output("integral", np.zeros(3), "m.s", "integral of u (+ noise)",
                    depends_on=["integral0[i]"])
        self.rng = np.random.default_rng(0)

    def validate_parameters(self):
        if not self.k > 0:
            raise ValueError(f"k = {self.k:g} must be > 0")
        if not self.noise >= 0:
            raise ValueError(f"noise = {self.noise:g} must be >= 0")

    def initialize(self):
        self.rng = np.random.default_rng(self.seed)
        self.integral[:] = self.integral0

    def compute_outputs(self):
        np.multiply(self.k, self.u, out=self.y)

    def step(self, t, h):
        if h > self.h_max * (1 + 1e-12):
            raise StepRejected(f"h = {h:g} s exceeds h_max = {self.h_max:g} s")
        if np.max(np.abs(self.u)) > self.u_max:
            raise StepRejected(f"|u| = {np.max(np.abs(self.u)):g} exceeds u_max = {self.u_max:g}")
        if not self.hold:
            du = self.u
            if self.noise > 0:
                du = du + self.noise * self.rng.standard_normal(3)
            self.integral += h * du

    def internal_state(self):
        return {"rng": self.rng.bit_generator.state}  # a dict of str and ints

    def restore_internal_state(self, state):
        self.rng.bit_generator.state = state["rng"]
