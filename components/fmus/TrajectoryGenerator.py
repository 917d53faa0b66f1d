"""FMU of the desired path: the paper's circle (Eq. 18) or a held tip, in actuator space; for
n sections the paper's path scaled to the arm's length, its redundancy resolved by a rule
(MODEL.md, "Arms of several sections")."""

import math

import numpy as np

from softarm.blocks import DEFAULTS, per_section
from softarm.bounds import BOUNDS
from softarm.fastpath import Plan
from softarm.fmi import BlockSlave
from softarm.sections import PAPER_LENGTH
from softarm.trajectory import CIRCLE, HOLD, RULES, UNIFORM_CURVATURE, PathEvaluator, TipPath

_PATH = TipPath()


def scaled_path(scale: float) -> TipPath:
    """The paper's path with every length times ``scale`` (the arm's length / 0.15 m)."""
    return TipPath(radius=scale * _PATH.radius, rate=_PATH.rate,
                   centre=tuple(scale * c for c in _PATH.centre),
                   hold_tip=tuple(scale * c for c in _PATH.hold_tip))


class TrajectoryGenerator(BlockSlave):
    """Desired tip path and its exact inverse kinematics q_d, qd_d, qdd_d."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = self.sections
        size = None if n == 1 else n
        scale = n * DEFAULTS.L0 / PAPER_LENGTH
        path = _PATH if n == 1 else scaled_path(scale)
        scaled = "" if n == 1 else f" (the paper's times {scale:g}, the arm's length / 0.15 m)"
        self.boolean_parameter("hold", False, "hold tip_hold instead of following the circle")
        self.parameter("radius", path.radius, "m", f"circle radius{scaled}")
        self.parameter("rate", path.rate, "rad/s", "angular rate on the circle")
        self.parameter("centre", np.array(path.centre), "m",
                       f"circle centre: tip_d = centre + (R sin wt, R cos wt, 0){scaled}")
        self.parameter("tip_hold", np.array(path.hold_tip), "m", "held tip in hold mode")
        each = "the arm" if n == 1 else "each section"
        self.parameter("L0", per_section(self, DEFAULTS.L0), "m",
                       f"nominal length of {each} (inverse kinematics)", size,
                       bound=BOUNDS["L0"])
        self.parameter("r", per_section(self, DEFAULTS.r), "m",
                       f"actuator radius of {each} (inverse kinematics)", size,
                       bound=BOUNDS["r"])
        spec = ["hold", "radius", "rate", "centre", "tip_hold", "L0", "r"]
        if n > 1:
            self.integer_parameter("redundancy", UNIFORM_CURVATURE, "how the 3n actuators "
                                   "follow the 3 tip coordinates: " + "; ".join(
                                       f"{k} = {v}" for k, v in RULES.items()),
                                   bound=BOUNDS["redundancy"])
            spec.append("redundancy")
        self.time = 0.0
        self.path = path
        self.evaluator = PathEvaluator(path, self.L0, self.r)
        out = self.evaluator.evaluate(0.0)
        N = self.actuators
        self.output("q_d", out[0:N], "m", "desired actuator lengths", depends_on=spec)
        self.output("qd_d", out[N:2 * N], "m/s", "desired actuator rates", depends_on=spec)
        self.output("qdd_d", out[2 * N:3 * N], "m/s2", "desired actuator accelerations",
                    depends_on=spec)
        self.output("tip_d", out[3 * N:], "m", "desired tip position x, y, z",
                    depends_on=spec)

    def _rule(self) -> int:
        return self.redundancy if self.sections > 1 else UNIFORM_CURVATURE

    def _evaluator(self, kernels) -> PathEvaluator:
        return PathEvaluator(self.path, self.L0, self.r, kernels, self._rule())

    def _current(self, e: PathEvaluator) -> bool:
        """Whether ``e`` evaluates this block's path, arm and rule."""
        return (e.path is self.path and e.rule == self._rule()
                and np.array_equal(e.L0, np.atleast_1d(self.L0))
                and np.array_equal(e.r, np.atleast_1d(self.r)))

    def make_path(self) -> TipPath:
        return TipPath(mode=HOLD if self.hold else CIRCLE, radius=self.radius, rate=self.rate,
                       centre=tuple(self.centre.tolist()), hold_tip=tuple(self.tip_hold.tolist()))

    def validate_parameters(self):
        path = self.make_path()  # L0 and r > 0: their declared bounds (checked before this)
        # the path must start above the base, with a finite reference (rate = 1e200 gives
        # qdd_d = inf): checked at the start time
        out = PathEvaluator(path, self.L0, self.r, None, self._rule()).evaluate(
            self.start_time)
        N = self.actuators
        for name, values in (("tip_d", out[3 * N:]), ("q_d", out[0:N]),
                             ("qd_d", out[N:2 * N]), ("qdd_d", out[2 * N:3 * N])):
            for i, v in enumerate(np.asarray(values, float).tolist()):
                if not math.isfinite(v):
                    raise ValueError(
                        f"{name}[{i + 1}] = {v} at t = {self.start_time} s is not finite: "
                        f"radius = {self.radius}, rate = {self.rate}, centre = "
                        f"{self.centre.tolist()}, tip_hold = {self.tip_hold.tolist()}")

    def initialize(self):
        self.path = self.make_path()
        self.time = self.start_time
        self.evaluator = self._evaluator(self.compiled_kernels())

    def compute_outputs(self):
        e = self.evaluator
        if not self._current(e):  # not initialized
            e = self.evaluator = self._evaluator(e.kernels)
        out = e.evaluate(self.time)
        N = self.actuators
        self.q_d[:], self.qd_d[:], self.qdd_d[:], self.tip_d[:] = (
            out[0:N], out[N:2 * N], out[2 * N:3 * N], out[3 * N:])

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
        if e.kernels is None or not self._current(e):
            return None
        return Plan(kernels.trajectory_step, kernels.trajectory_outputs,
                    kernels.TRAJECTORY_FIELDS, lambda: {"time": [self.time]},
                    lambda: {"path": e._path, "arm": e._arm, "atanc": e._atanc},
                    self._fast_unpack)

    def _fast_unpack(self, views):
        self.time = float(views["time"][0])
