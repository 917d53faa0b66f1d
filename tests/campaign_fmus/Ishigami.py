"""Test-only FMU: the Ishigami function y = sin x1 + a sin^2 x2 + b x3^4 sin x1, whose Sobol
indices are known in closed form (x_i uniform on [-pi, pi]). Declares min/max = -+pi on the
x_i, so the campaign's range check has declared bounds to test against."""

import math

from softarm.fmi import BlockSlave


class Ishigami(BlockSlave):
    """y(x1, x2, x3), no state."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in ("x1", "x2", "x3"):
            self.parameter(name, 0.0, "1", "input factor in [-pi, pi]")
        self.parameter("a", 7.0, "1", "Ishigami's a")
        self.parameter("b", 0.1, "1", "Ishigami's b")
        self.output("y", 0.0, "1", "the Ishigami function",
                    depends_on=["x1", "x2", "x3", "a", "b"])

    def compute_outputs(self):
        self.y = (math.sin(self.x1) + self.a * math.sin(self.x2) ** 2
                  + self.b * self.x3**4 * math.sin(self.x1))

    def step(self, t, h):
        pass

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options)
        for sv in root.find("ModelVariables"):
            if sv.get("name") in ("x1", "x2", "x3"):
                sv.find("Real").set("min", repr(-math.pi))
                sv.find("Real").set("max", repr(math.pi))
        return root
