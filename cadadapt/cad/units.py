"""Length units: the names cadadapt accepts, their length in mm, OCCT's names.

A model is read in its file's own units unless the user asks for others
(``load_cad(path, units="mm")``, ``--units mm``): grids made for a file by
other tools are in the file's units. OCCT converts what it reads into its
"cascade" unit (``xstep.cascade.unit``, mm by default); cadadapt sets that
unit to the one wanted for the read (:func:`cadadapt.cad.kernel.length_unit`).
Pure Python (no OCP): the command line checks ``--units`` with it.
"""

from __future__ import annotations

from ..errors import UserInputError

__all__ = ["UNIT_MM", "OCCT_UNIT", "canonical_unit", "unit_of_mm", "IGES_FLAG_UNIT"]

#: Length of each unit in mm (the units of IGES's units flag, which are
#: also OCCT's ``xstep.cascade.unit`` values).
UNIT_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "km": 1.0e6, "um": 1.0e-3,
           "inch": 25.4, "ft": 304.8, "mi": 1609344.0, "mil": 0.0254, "uin": 2.54e-5}

#: OCCT's name of each unit (``xstep.cascade.unit``, ``write.step.unit``).
OCCT_UNIT = {"mm": "MM", "cm": "CM", "m": "M", "km": "KM", "um": "UM",
             "inch": "INCH", "ft": "FT", "mi": "MI", "mil": "MIL", "uin": "UIN"}

#: The unit of each IGES units flag (global parameter 14).
IGES_FLAG_UNIT = {1: "inch", 2: "mm", 4: "ft", 5: "mi", 6: "m", 7: "km", 8: "mil", 9: "um", 10: "cm",
                  11: "uin"}

_ALIASES = {"in": "inch", "inches": "inch", '"': "inch", "millimetre": "mm", "millimeter": "mm",
            "millimetres": "mm", "millimeters": "mm", "centimetre": "cm", "centimeter": "cm",
            "metre": "m", "meter": "m", "metres": "m", "meters": "m", "kilometre": "km",
            "kilometer": "km", "micrometre": "um", "micrometer": "um", "micron": "um", "µm": "um",
            "foot": "ft", "feet": "ft", "mile": "mi", "miles": "mi", "microinch": "uin"}


def canonical_unit(name) -> str:
    """The canonical name of a unit given as ``"mm"``, ``"MM"``, ``"inch"``,
    ``"in"``, ``"metre"``...

    Raises
    ------
    UserInputError
        Not a length unit cadadapt knows.
    """
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in UNIT_MM:
        raise UserInputError(f"units {name!r}: expected one of {', '.join(UNIT_MM)}")
    return key


def unit_of_mm(length_mm: float, rtol: float = 1e-9) -> str | None:
    """The unit whose length is ``length_mm`` mm, None if none is."""
    for name, mm in UNIT_MM.items():
        if abs(length_mm - mm) <= rtol * mm:
            return name
    return None
