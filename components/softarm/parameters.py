"""Physical parameters of the one-section arm, with the paper's values (Table I, MODEL.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from .bounds import BOUNDS

#: The paper's initial tip position (m): the arm starts at rest here (MODEL.md).
INITIAL_TIP = (-0.0990, -0.0017, 0.1067)


def _triple(value: float) -> np.ndarray:
    return np.full(3, float(value))


@dataclass(frozen=True)
class ArmParameters:
    """Parameters of the plant model ``M qdd + C qd + D qd + K q + G + H = tau``.

    Attributes (SI units):
        m: mass of the section, kg.
        L0: nominal (unextended) length, m.
        r: radius at which the three actuators sit around the backbone, m.
        Ixx: moment of inertia of the unit-mass disk slices about x; the kinetic energy uses
            Izz = 2 Ixx (thin disks). Default m r**2 / 4 (MODEL.md), kg m^2.
        g: z component of gravity, m/s^2 (the paper's g = -9.81; gravity acts along -z).
        K, D: diagonal stiffness (N/m) and damping (N s/m) per actuator.
        alpha_h (N/m), beta_h (1/m), gamma_h (1/m): Bouc-Wen constants, per actuator.
        hysteresis: whether the Bouc-Wen force H acts.
    """

    m: float = 0.13
    L0: float = 0.15
    r: float = 0.0125
    Ixx: float | None = None
    g: float = -9.81
    K: np.ndarray = field(default_factory=lambda: _triple(1700.0))
    D: np.ndarray = field(default_factory=lambda: _triple(110.0))
    alpha_h: np.ndarray = field(default_factory=lambda: _triple(23.705))
    beta_h: np.ndarray = field(default_factory=lambda: _triple(1.7267))
    gamma_h: np.ndarray = field(default_factory=lambda: _triple(-42.593))
    hysteresis: bool = True

    def __post_init__(self) -> None:
        for name in ("K", "D", "alpha_h", "beta_h", "gamma_h"):
            value = np.array(np.broadcast_to(np.asarray(getattr(self, name), float), (3,)))
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.Ixx is None:
            object.__setattr__(self, "Ixx", self.m * self.r**2 / 4.0)
        for message in self.problems():
            raise ValueError(message)

    def problems(self) -> list[str]:
        """Messages naming each invalid parameter and its value (empty when all are valid)."""
        found = []
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "hysteresis":
                continue
            for i, v in enumerate(np.atleast_1d(value)):
                label = f"{f.name}[{i + 1}]" if np.ndim(value) else f.name
                if not math.isfinite(float(v)):
                    found.append(f"{label} = {v} is not finite")
        # the ranges of softarm.bounds (non-finite values are reported above)
        for name in ("m", "L0", "r", "Ixx", "K", "D"):
            value, bound = getattr(self, name), BOUNDS[name]
            for i, v in enumerate(np.atleast_1d(value).tolist()):
                label = f"{name}[{i + 1}]" if np.ndim(value) else name
                if math.isfinite(v) and not bound.contains(v):
                    found.append(bound.message(label, v))
        return found
