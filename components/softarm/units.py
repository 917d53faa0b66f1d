"""SI units of the FMU variables as FMI 2.0 ``BaseUnit`` exponents.

A unit is written as the FMUs declare it: factors joined by ``.``, an optional ``/`` before
the denominator, each factor a symbol with an optional integer exponent (``N.s/m``,
``kg.m2``, ``1/s2``, ``rad/s``); ``1`` is dimensionless. :func:`base_unit` gives the
exponents of kg, m, s and rad (the FMI attribute names) and the factor (always 1: every unit
here is coherent SI).
"""

from __future__ import annotations

import re

#: the symbols the FMUs use, in base-unit exponents (N = kg m s^-2)
SYMBOLS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
}
_FACTOR = re.compile(r"([A-Za-z]+)(-?\d+)?")


def _side(text: str, sign: int, unit: str, into: dict[str, int]) -> None:
    if text == "1":
        return
    for factor in text.split("."):
        match = _FACTOR.fullmatch(factor)
        if match is None or match.group(1) not in SYMBOLS:
            raise ValueError(f"unit {unit!r}: {factor!r} is not one of the symbols "
                             f"{', '.join(SYMBOLS)} with an optional integer exponent")
        power = sign * int(match.group(2) or 1)
        for base, exponent in SYMBOLS[match.group(1)].items():
            into[base] = into.get(base, 0) + power * exponent


def base_unit(unit: str) -> dict[str, str]:
    """The FMI 2.0 ``BaseUnit`` attributes of ``unit`` (non-zero exponents, and ``factor``);
    ValueError naming the unit when it is not of the form above."""
    numerator, slash, denominator = unit.partition("/")
    if not numerator or (slash and not denominator):
        raise ValueError(f"unit {unit!r} is empty on one side of '/'")
    exponents: dict[str, int] = {}
    _side(numerator, 1, unit, exponents)
    if slash:
        _side(denominator, -1, unit, exponents)
    attributes = {k: str(v) for k, v in exponents.items() if v}
    attributes["factor"] = "1"
    return attributes


__all__ = ["base_unit", "SYMBOLS"]
