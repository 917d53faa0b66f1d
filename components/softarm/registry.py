"""Controller registration, FMU side: one decorator line makes an FMU class a study controller.

    from softarm.registry import controller

    @controller("pdfl", hysteresis_compensation=False)
    @controller("pdfl_hc", hysteresis_compensation=True)
    class PDFLController(ControllerBlock):
        ...

Each decorator registers one *controller name* (the ``controller`` column of ``metrics.csv``,
the ``--controller`` of ``softarm export-ssp`` and ``softarm stability``) as the decorated FMU
with fixed parameter values. The record is a tuple of :class:`ControllerVariant` kept on the
class itself (attribute ``controller_variants``), not in a module-level table: the co-simulation
side (``cosim.runtime.registry``) finds the classes by importing the FMU scripts, so a user's
controller is registered exactly as the built-in ones are, and the FMU's bundled copy of this
package carries nothing but the decorator.

Parameter values are given by FMI name; a vector's base name (``gamma`` for ``gamma[1..3]``)
sets every element. ``study_parameters`` maps an FMI parameter to an attribute of the study
(``cosim.studies.scenarios.Study``) whose value it takes, for gains the paper varies by study
(the adaptive gain is 1e5 in studies 2 and 3, 1e3 in study 4).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

#: the class attribute holding a class's own registrations
ATTRIBUTE = "controller_variants"
#: a controller name: used in file names (study1_<name>.csv) and CSV columns
NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class ControllerVariant:
    """One registered controller: an FMU class with fixed parameter values.

    Attributes:
        name: the controller name (lower case, digits, ``_``).
        parameters: FMI parameter (or vector base) name -> value.
        study_parameters: FMI parameter (or vector base) name -> attribute of the study.
        description: one line for listings and the documentation.
    """

    name: str
    parameters: Mapping[str, float | int | bool] = field(default_factory=dict)
    study_parameters: Mapping[str, str] = field(default_factory=dict)
    description: str = ""


def controller(name: str, *, description: str = "",
               study_parameters: Mapping[str, str] | None = None,
               **parameters: float | int | bool) -> Callable[[type], type]:
    """Class decorator registering the FMU class as controller ``name`` with ``parameters``.

    Stacked decorators register several names; they are listed top first. ValueError for a
    name that is not lower case letters, digits and ``_`` (starting with a letter), or that
    the class already registers.
    """
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(f"controller name {name!r} must be lower case letters, digits and '_',"
                         " starting with a letter")
    variant = ControllerVariant(name, dict(parameters), dict(study_parameters or {}),
                                description)

    def register(cls: type) -> type:
        own = variants(cls)
        if any(v.name == name for v in own):
            raise ValueError(f"{cls.__name__} registers the controller {name!r} twice")
        # decorators apply bottom-up: prepend, so the listing follows the source order
        setattr(cls, ATTRIBUTE, (variant, *own))
        return cls

    return register


def variants(cls: type) -> tuple[ControllerVariant, ...]:
    """The controllers ``cls`` itself registers (a subclass inherits none: it is another FMU)."""
    return tuple(cls.__dict__.get(ATTRIBUTE, ()))


__all__ = ["ControllerVariant", "controller", "variants"]
