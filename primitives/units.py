"""Units of the quantities a robot model exchanges, and their conversion to the project's SI.

A unit is known by name (``UNITS``, with the spellings tools write: ``N.m``, ``N·m``, ``Nm``...)
or built from an FMU's declared base unit (SI exponents, factor, offset: ``Unit.of_base``).
Converting is ``value_in_unit = (si - offset) * per_si`` and back ``si = value / per_si +
offset``: the same two operations for a unit however it is given, so a variable in degrees
gives the same numbers whether its unit is declared, given by name or implied by a shorthand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

# a quantity's SI dimension: exponents of (kg, m, s, rad)
Dimension = tuple[int, int, int, int]

ANGLE: Final = "angle"
ANGULAR_SPEED: Final = "angular speed"
LENGTH: Final = "length"
SPEED: Final = "speed"
TORQUE: Final = "torque"
MASS: Final = "mass"
INERTIA: Final = "inertia"
COUNT: Final = "count"

# each quantity: its SI unit and the dimensions a unit of it may have (an angle may be written
# as the plain number it is in SI, rad being 1)
QUANTITIES: Final[dict[str, tuple[str, tuple[Dimension, ...]]]] = {
    ANGLE: ("rad", ((0, 0, 0, 1), (0, 0, 0, 0))),
    ANGULAR_SPEED: ("rad/s", ((0, 0, -1, 1), (0, 0, -1, 0))),
    LENGTH: ("m", ((0, 1, 0, 0),)),
    SPEED: ("m/s", ((0, 1, -1, 0),)),
    TORQUE: ("N.m", ((1, 2, -2, 0),)),
    MASS: ("kg", ((1, 0, 0, 0),)),
    INERTIA: ("kg.m2", ((1, 2, 0, 0),)),
    COUNT: ("1", ((0, 0, 0, 0),)),
}


@dataclass(frozen=True, slots=True)
class Unit:
    """A unit: its name, dimension and how many of it make one SI unit (plus an offset)."""

    name: str
    dimension: Dimension
    per_si: float = 1.0
    offset: float = 0.0

    def to_unit(self, si: float) -> float:
        return (si - self.offset) * self.per_si if self.offset else si * self.per_si

    def to_si(self, value: float) -> float:
        return value / self.per_si + self.offset if self.offset else value / self.per_si

    @property
    def is_si(self) -> bool:
        return self.per_si == 1.0 and self.offset == 0.0

    def fits(self, quantity: str) -> bool:
        return self.dimension in QUANTITIES[quantity][1]

    def same_as(self, other: Unit) -> bool:
        """The same conversion (a tool's rounded factor for a unit of that name included)."""
        return (
            self.dimension == other.dimension
            and math.isclose(self.per_si, other.per_si, rel_tol=1e-9)
            and math.isclose(self.offset, other.offset, abs_tol=1e-12)
        )

    @staticmethod
    def of_base(name: str, dimension: Dimension, factor: float, offset: float = 0.0) -> Unit:
        """A unit an FMU defines by its base unit (si = factor * value + offset). A known unit
        of that name and conversion is taken as known (tools round pi/180 differently)."""
        declared = Unit(name, dimension, 1.0 / factor, offset)
        known = lookup(name)
        if known is not None and known.same_as(declared):
            return known
        return declared


_DEG = 180.0 / math.pi
_RPM = 30.0 / math.pi  # rev/min per rad/s
_ANGLE, _ANG_SPEED, _LENGTH, _SPEED = (0, 0, 0, 1), (0, 0, -1, 1), (0, 1, 0, 0), (0, 1, -1, 0)
_NAMES: Final[dict[tuple[str, ...], Unit]] = {
    ("rad",): Unit("rad", _ANGLE),
    ("deg", "degree", "degrees", "°"): Unit("deg", _ANGLE, _DEG),
    ("rad/s", "rad.s-1", "rad s-1"): Unit("rad/s", _ANG_SPEED),
    ("1/s", "s-1"): Unit("1/s", (0, 0, -1, 0)),
    ("deg/s", "°/s", "degree/s"): Unit("deg/s", _ANG_SPEED, _DEG),
    ("rpm", "rev/min", "r/min", "1/min"): Unit("rpm", _ANG_SPEED, _RPM),
    ("m",): Unit("m", _LENGTH),
    ("cm",): Unit("cm", _LENGTH, 100.0),
    ("mm",): Unit("mm", _LENGTH, 1000.0),
    ("km",): Unit("km", _LENGTH, 0.001),
    ("m/s", "m.s-1", "m s-1"): Unit("m/s", _SPEED),
    ("cm/s",): Unit("cm/s", _SPEED, 100.0),
    ("mm/s",): Unit("mm/s", _SPEED, 1000.0),
    ("km/h", "kph"): Unit("km/h", _SPEED, 3.6),
    ("N.m", "N·m", "Nm", "N*m", "N m", "m.N"): Unit("N.m", (1, 2, -2, 0)),
    ("mN.m", "mN·m", "mNm"): Unit("mN.m", (1, 2, -2, 0), 1000.0),
    ("kg",): Unit("kg", (1, 0, 0, 0)),
    ("g",): Unit("g", (1, 0, 0, 0), 1000.0),
    ("kg.m2", "kg·m2", "kg·m²", "kg.m^2", "kg*m^2", "kg*m2", "kg m2", "kg.m²"): Unit(
        "kg.m2", (1, 2, 0, 0)
    ),
    ("1", ""): Unit("1", (0, 0, 0, 0)),
}
UNITS: Final[dict[str, Unit]] = {alias: u for names, u in _NAMES.items() for alias in names}
KNOWN: Final = tuple(u.name for u in _NAMES.values() if u.name != "1")


def lookup(name: str) -> Unit | None:
    """The known unit of this name (None if unknown)."""
    return UNITS.get(name.strip())


def si(quantity: str) -> Unit:
    """The project's unit of ``quantity``."""
    found = lookup(QUANTITIES[quantity][0])
    assert found is not None
    return found
