"""FMU of the desired path: the paper's circle (Eq. 18) or a held tip, in actuator space."""

import math

import numpy as np

from softarm.blocks import DEFAULTS
from softarm.bounds import BOUNDS
from softarm.fastpath import Plan
from softarm.fmi import BlockSlave
from softarm.trajectory import CIRCLE, HOLD, PathEvaluator, TipPath

_PATH = TipPath()


class TrajectoryGenerator(BlockSlave):
    """Desired tip path and its exact inverse kinematics q_d, qd_d, qdd_d."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.boolean_parameter("hold", False, "hold tip_hold instead of following the circle")
        self.parameter("radius", _PATH.radius, "m", "circle radius")
        self.parameter("rate", _PATH.rate, "rad/s", "angular rate on the circle")
        self.parameter("centre", np.array(_PATH.centre), "m",
                       "circle centre: tip_d = centre + (R sin wt, R cos wt, 0)")
        self.parameter("tip_hold", np.array(_PATH.hold_tip), "m", "held tip in hold mode")
        self.parameter("L0", DEFAULTS.L0, "m", "nominal length of the arm (inverse kinematics)",
                       bound=BOUNDS["L0"])
        self.parameter("r", DEFAULTS.r, "m", "actuator radius of the arm (inverse kinematics)",
                       bound=BOUNDS["r"])
        spec = ["hold", "radius", "rate", "centre", "tip_hold", "L0", "r"]
        ref = _PATH.reference(0.0, DEFAULTS.L0, DEFAULTS.r)
        self.output("q_d", ref.q_d, "m", "desired actuator lengths", depends_on=spec)
        self.output("qd_d", ref.qd_d, "m/s", "desired actuator rates", depends_on=spec)
        self.output("qdd_d", ref.qdd_d, "m/s2", "desired actuator accelerations",
                    depends_on=spec)
        self.output("tip_d", _PATH.tip(0.0)[0], "m", "desired tip position x, y, z",
                    depends_on=spec)
        self.time = 0.0
        self.path = _PATH
        self.evaluator = PathEvaluator(_PATH, DEFAULTS.L0, DEFAULTS.r)

    def make_path(self) -> TipPath:
        return TipPath(mode=HOLD if self.hold else CIRCLE, radius=self.radius, rate=self.rate,
                       centre=tuple(self.centre.tolist()), hold_tip=tuple(self.tip_hold.tolist()))

    def validate_parameters(self):
        path = self.make_path()  # L0 and r > 0: their declared bounds (checked before this)
        # the path must start above the base, with a finite reference (rate = 1e200 gives
        # qdd_d = inf): checked at the start time
        ref, tip = path.reference_and_tip(self.start_time, self.L0, self.r)
        for name, values in (("tip_d", tip), ("q_d", ref.q_d), ("qd_d", ref.qd_d),
                             ("qdd_d", ref.qdd_d)):
            for i, v in enumerate(np.asarray(values, float).tolist()):
                if not math.isfinite(v):
                    raise ValueError(
                        f"{name}[{i + 1}] = {v} at t = {self.start_time} s is not finite: "
                        f"radius = {self.radius}, rate = {self.rate}, centre = "
                        f"{self.centre.tolist()}, tip_hold = {self.tip_hold.tolist()}")

    def initialize(self):
        self.path = self.make_path()
        self.time = self.start_time
        self.evaluator = PathEvaluator(self.path, self.L0, self.r, self.compiled_kernels())

    def compute_outputs(self):
        e = self.evaluator
        if e.path is not self.path or e.L0 != self.L0 or e.r != self.r:  # not initialized
            e = self.evaluator = PathEvaluator(self.path, self.L0, self.r, e.kernels)
        out = e.evaluate(self.time)
        self.q_d[:], self.qd_d[:], self.qdd_d[:], self.tip_d[:] = (out[0:3], out[3:6],
                                                                   out[6:9], out[9:12])

    def step(self, t, h):
        self.time = t + h

    def internal_state(self):
        return {"time": self.time}

    def restore_internal_state(self, state):
        self.time = state["time"]

    # per step (BlockSlave.do_step): the time is the whole internal state
    def step_snapshot(self):
        return self.time

    def step_restore(self, snapshot):
        self.time = snapshot

    def step_non_finite(self):
        time = self.time
        return None if time - time == 0.0 else super().step_non_finite()

    # the compiled step path (softarm/fastpath.py): kernel_code.trajectory_step and _outputs
    def fast_plan(self, kernels):
        e = self.evaluator
        if e.kernels is None or e.path is not self.path or e.L0 != self.L0 or e.r != self.r:
            return None
        return Plan(kernels.trajectory_step, kernels.trajectory_outputs,
                    kernels.TRAJECTORY_FIELDS, lambda: {"time": [self.time]},
                    lambda: {"path": e._path, "arm": e._arm, "atanc": e._atanc},
                    self._fast_unpack)

    def _fast_unpack(self, views):
        self.time = float(views["time"][0])
