"""FMU of the position sensor: y = q + white noise (MODEL.md "Measurement noise")."""

import numpy as np

from softarm.bounds import BOUNDS
from softarm.fastpath import Plan
from softarm.fmi import BlockSlave, all_finite
from softarm.sensor import DEFAULT_SEED, NoisySensor


class Sensor(BlockSlave):
    """y = q + white noise, one sample per communication step; the same seed, the same run."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.input("q", np.zeros(self.actuators), "m", "true actuator lengths")
        self.parameter("noise_std", 1e-4, "m", "standard deviation per actuator per sample",
                       bound=BOUNDS["noise_std"])
        self.integer_parameter("seed", DEFAULT_SEED, "seed of the PCG64 noise generator",
                               bound=BOUNDS["seed"])
        self.output("y", np.zeros(self.actuators), "m", "measured actuator lengths",
                    depends_on=["q[i]", "noise_std", "seed"])
        self.sensor = NoisySensor(0.0, DEFAULT_SEED, self.actuators)

    def validate_parameters(self):
        NoisySensor(self.noise_std, self.seed, self.actuators)

    def initialize(self):
        self.sensor = NoisySensor(self.noise_std, self.seed, self.actuators)

    def compute_outputs(self):
        self.y[:] = self.sensor.measure(self.q)

    def step(self, t, h):
        self.sensor.advance()

    def internal_state(self):
        return {"sensor": self.sensor.state()}

    def restore_internal_state(self, state):
        self.sensor.set_state(state["sensor"])

    # per step (BlockSlave.do_step): the generator's state dict is numpy's fresh one, which
    # nothing changes (NoisySensor keeps it read-only), so it needs no deep copy, and it holds
    # ints only: the noise is all a check has to look at
    def step_snapshot(self):
        return self.sensor.state()

    def step_restore(self, snapshot):
        self.sensor.set_state(snapshot)

    def step_non_finite(self):
        return None if all_finite(self.sensor.noise.tolist()) else super().step_non_finite()

    # the compiled step path (softarm/fastpath.py): kernel_code.sensor_step and _outputs take
    # the noise from a block of samples drawn ahead from a copy of the generator; a pull moves
    # the generator itself past the samples used, so its state is always the Python one's
    def fast_plan(self, kernels):
        return Plan(kernels.sensor_step, kernels.sensor_outputs, kernels.SENSOR_FIELDS,
                    lambda: {"noise": self.sensor.noise, "index": [0.0]},
                    lambda: {"block": self.sensor.draws_ahead(SAMPLES_AHEAD)},
                    self._fast_unpack)

    def _fast_unpack(self, views):
        self.sensor.skip(int(views["index"][0]), views["noise"])


#: noise samples the step path draws at a time (a Python call every so many steps)
SAMPLES_AHEAD = 1024
