"""The unit of each variable an FMU robot's mapping uses: the one the FMU declares (its unit
definitions, factor and offset), else the one the mapping gives (``units``), else the
``angles = "deg"`` shorthand, else the project's SI; a unit that does not fit what the variable
is mapped as, an unknown one and one that contradicts the FMU's are problems, each with its key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Final

from primitives.units import (
    ANGLE,
    ANGULAR_SPEED,
    QUANTITIES,
    Unit,
    lookup,
    si,
)
from scenarios.fmu_map import (
    FmuMapSpec,
)

SOURCES: Final = ("declared in the FMU", "given in units", 'angles = "deg"', "the project's SI")


class UnitsOfVariables:
    """The units part of a mapping's resolver (``plant.fmu.mapping``): what it needs of it."""

    where: str
    m: FmuMapSpec
    fmu: str
    variables: dict[str, Any]
    defined: dict[str, Any]
    units: dict[str, tuple[str, str]]

    def add(self, key: str, message: str) -> None:
        raise NotImplementedError

    def unit(self, v: Any, quantity: str, role: str) -> Unit:
        """The unit of variable ``v`` mapped as ``role``, a ``quantity``."""
        name = v.name
        ukey = f"{self.where}.units.{name}"
        declared_name = getattr(v, "unit", None) or getattr(
            getattr(v, "declaredType", None), "unit", None
        )
        declared = self.declared(declared_name, name) if declared_name else None
        given_name = self.m.units.get(name)
        given = lookup(given_name) if given_name else None
        shorthand = None
        if self.m.angles == "deg" and quantity in (ANGLE, ANGULAR_SPEED):
            shorthand = lookup("deg" if quantity == ANGLE else "deg/s")
        if declared is not None and given is not None and not declared.same_as(given):
            self.add(
                ukey,
                f"{given.name!r} contradicts the unit {name!r} declares in the FMU "
                f"({declared_name!r})",
            )
        if declared is not None and shorthand is not None and not declared.same_as(shorthand):
            self.add(
                f"{self.where}.angles",
                f"'deg' contradicts the unit {name!r} declares in the FMU ({declared_name!r}): "
                "map its unit per variable instead (units = { ... })",
            )
        if declared is None and declared_name and given is None:
            self.add(
                ukey,
                f"{name!r} declares the unit {declared_name!r}, which the project does not know "
                f"and the FMU does not define: give its unit ({', '.join(QUANTITIES)})",
            )
        unit, source = si(quantity), SOURCES[3]
        if declared is not None:
            unit, source = declared, SOURCES[0]
        elif given is not None:
            unit, source = given, SOURCES[1]
        elif shorthand is not None:
            unit, source = shorthand, SOURCES[2]
        if not unit.fits(quantity):
            fits = next((q for q in QUANTITIES if unit.fits(q)), "no quantity the project uses")
            self.add(
                ukey if source == SOURCES[1] else f"{self.where}.{self.section_of(role)}",
                f"{name!r} is in {unit.name!r} ({source}), a unit of {fits}, but {role} is "
                f"a{'n' if quantity[0] in 'aeiou' else ''} {quantity} "
                f"({QUANTITIES[quantity][0]})",
            )
        self.units[name] = (unit.name, source)
        return unit

    def section_of(self, role: str) -> str:
        for section, table in (
            ("inputs", self.m.inputs),
            ("outputs", self.m.outputs or {}),
            ("initial", self.m.initial),
            ("displace", self.m.displace),
            ("parameters", self.m.parameters),
        ):
            if role in table:
                return f"{section}.{role}"
        return role

    def declared(self, unit_name: str, var: str) -> Unit | None:
        """The unit an FMU variable declares: from its UnitDefinitions, or known by name."""
        defined = self.defined.get(unit_name)
        base = getattr(defined, "baseUnit", None)
        if base is None:
            return lookup(unit_name)
        others = [e for e in ("A", "K", "mol", "cd") if getattr(base, e, 0)]
        dimension = (int(base.kg), int(base.m), int(base.s), int(base.rad))
        if others:
            dimension = (99, 99, 99, 99)  # (a dimension no quantity of a robot has)
        factor = float(base.factor)
        if not (math.isfinite(factor) and factor != 0.0):
            self.add(
                f"{self.where}.units.{var}",
                f"the FMU defines {unit_name!r} with a factor of {base.factor!r}",
            )
            return None
        return Unit.of_base(unit_name, dimension, factor, float(base.offset))

    def check_units_table(self, outputs: Mapping[str, str]) -> None:
        mapped = self.m.variables() | set(outputs.values())
        for name in self.m.units:
            if name not in mapped:
                self.add(
                    f"{self.where}.units.{name}",
                    f"{name!r} is not a variable this mapping uses"
                    + ("" if name in self.variables else f" ({self.fmu} has no such variable)"),
                )
