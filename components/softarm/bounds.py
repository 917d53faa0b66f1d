"""The ranges the model enforces on its parameters, declared once.

Each :class:`Bound` is read twice: by the check that refuses a value (the plain laws and the
FMU base class) and by the FMU declaration, which writes it as the variable's ``min``/``max``
in modelDescription.xml. So the XML can never advertise a range other than the one refused.

FMI's ``min``/``max`` are inclusive. A strict ``x > 0`` is written as ``min = 5e-324``, the
smallest positive double: for every double, ``x >= 5e-324`` holds exactly when ``x > 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .integrator import METHODS
from .kinematics import REDUNDANCY_RULES

#: the smallest positive double (a subnormal): ``x >= SMALLEST_POSITIVE`` iff ``x > 0``
SMALLEST_POSITIVE = math.ulp(0.0)


@dataclass(frozen=True)
class Bound:
    """Inclusive range ``min <= x <= max`` of a parameter (None: unbounded on that side);
    ``text`` is how the refusal reads after ``name = value``."""

    min: float | None = None
    max: float | None = None
    text: str = ""

    def contains(self, value: float) -> bool:
        """True when ``value`` is finite and inside the range."""
        v = float(value)
        return (math.isfinite(v) and (self.min is None or v >= self.min)
                and (self.max is None or v <= self.max))

    def message(self, label: str, value: float) -> str:
        """``"Kp[1] = -1.0 must be a finite number > 0"``."""
        return f"{label} = {_number(value)} {self.text}"

    def check(self, name: str, value) -> None:
        """Raise ValueError naming the first element of ``value`` (a number or a vector,
        labelled ``name[i]``) outside the range."""
        if np.ndim(value) == 0:
            if not self.contains(value):
                raise ValueError(self.message(name, value))
            return
        for i, v in enumerate(np.asarray(value, float).tolist()):
            if not self.contains(v):
                raise ValueError(self.message(f"{name}[{i + 1}]", v))


def _number(value) -> str:
    if isinstance(value, bool | int | np.integer):
        return str(int(value))
    return str(float(value))


POSITIVE = Bound(min=SMALLEST_POSITIVE, text="must be > 0")
NON_NEGATIVE = Bound(min=0.0, text="must be >= 0")
FINITE_POSITIVE = Bound(min=SMALLEST_POSITIVE, text="must be a finite number > 0")
FINITE_NON_NEGATIVE = Bound(min=0.0, text="must be a finite number >= 0")
METHOD = Bound(min=min(METHODS), max=max(METHODS), text="is not one of " + ", ".join(
    f"{k} ({v})" for k, v in METHODS.items()))
assert set(METHODS) == set(range(min(METHODS), max(METHODS) + 1))  # a range is the set
REDUNDANCY = Bound(min=min(REDUNDANCY_RULES), max=max(REDUNDANCY_RULES),
                   text="is not one of " + ", ".join(
                       f"{k} ({v.split(':')[0]})" for k, v in REDUNDANCY_RULES.items()))

#: the bound of each parameter, by the name the laws and the FMUs give it
BOUNDS: dict[str, Bound] = {
    # the arm (ArmParameters; a controller's model K_hat, D_hat uses K's and D's)
    "m": POSITIVE, "L0": POSITIVE, "r": POSITIVE, "Ixx": NON_NEGATIVE,
    "K": NON_NEGATIVE, "D": NON_NEGATIVE,
    # controller gains
    "K_kin": FINITE_POSITIVE, "Kp": FINITE_POSITIVE, "Kd": FINITE_POSITIVE,
    "Lambda": FINITE_POSITIVE, "K_G": FINITE_POSITIVE,
    "gamma": FINITE_NON_NEGATIVE, "sigma": FINITE_NON_NEGATIVE,
    # observer gains
    "g1": FINITE_POSITIVE, "g2": FINITE_POSITIVE,
    # integration settings (plant, observer)
    "method": METHOD, "rtol": FINITE_POSITIVE, "atol": FINITE_POSITIVE,
    "max_step": FINITE_POSITIVE,
    # sensor (PCG64 takes seeds >= 0)
    "noise_std": FINITE_NON_NEGATIVE, "seed": Bound(min=0, text="must be an integer >= 0"),
    # trajectory of n sections
    "redundancy": REDUNDANCY,
}

__all__ = ["Bound", "BOUNDS", "SMALLEST_POSITIVE"]
