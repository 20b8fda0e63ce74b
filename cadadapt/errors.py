"""The exception tree of cadadapt.

Every error a user can cause derives from :class:`CadadaptError` *and* from
the built-in exception a Python user would expect (``ValueError`` for bad
input, ``FileNotFoundError`` for a missing file, ``RuntimeError`` for a
numerical method that gave up), so ``except ValueError`` keeps working.

The command line maps :class:`UserInputError` to exit status 2 and
:class:`AdaptationInvalid` to exit status 3; anything else is a bug (1).
"""

from __future__ import annotations

__all__ = [
    "CadadaptError",
    "UserInputError",
    "InputFileNotFound",
    "CadReadError",
    "IgesEntityError",
    "GridReadError",
    "GridWriteError",
    "ComponentError",
    "DeformationSpecError",
    "NotOnCadError",
    "AdaptationInvalid",
    "DeformedCadInvalid",
]


class CadadaptError(Exception):
    """Base class of every error raised on purpose by cadadapt."""


class UserInputError(CadadaptError):
    """Bad input or usage: the CLI exits with status 2."""


class InputFileNotFound(UserInputError, FileNotFoundError):
    """An input file does not exist or is not a regular, readable file."""


class CadReadError(UserInputError, ValueError):
    """A CAD file is empty, garbled, truncated, of the wrong format, or OCCT
    could not translate it into faces."""

    def __init__(self, path, message: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


class IgesEntityError(CadReadError):
    """One entity of an IGES file cannot be read; names the entity and line."""

    def __init__(self, path, message: str, *, entity_type: int | None = None,
                 directory_line: int | None = None, line: int | None = None):
        self.entity_type = entity_type
        self.directory_line = directory_line
        self.line = line
        super().__init__(path, message)


class GridReadError(UserInputError, ValueError):
    """A grid file cannot be read or has inconsistent association arrays."""


class GridWriteError(UserInputError, ValueError):
    """A grid cannot be written where asked (e.g. onto an input file)."""


class ComponentError(UserInputError, ValueError):
    """A component name or a face list given by the user does not fit the CAD."""


class DeformationSpecError(UserInputError, ValueError):
    """A deformation specification is malformed or impossible."""


class NotOnCadError(UserInputError, ValueError):
    """Too many grid vertices lie farther from the CAD than the tolerance."""


class FieldNotFound(UserInputError, ValueError, KeyError):
    """A grid has no array of the name asked for (a ``ValueError`` and a
    ``KeyError``; the CLI's exit 2).

    Attributes
    ----------
    field : str
        The name asked for.
    available : list of str
        The point (and cell) arrays the grid has.
    """

    def __init__(self, field, available, where: str = "the grid"):
        self.field = str(field)
        self.available = list(available)
        super().__init__(f"field {self.field!r} is not an array of {where} "
                         f"(it has: {', '.join(self.available) or 'no arrays'})")

    def __str__(self):              # not KeyError's quoted repr
        return str(self.args[0])


class AdaptationInvalid(CadadaptError, RuntimeError):
    """The adaptation ran but the grid it produced is not valid (exit 3)."""

    def __init__(self, message: str, report: dict | None = None):
        self.report = report
        super().__init__(message)


class DeformedCadInvalid(AdaptationInvalid):
    """The deformed CAD cannot be written (``--cad-out``, ``save_step``) or
    meshed as a valid model: its faces no longer meet along an edge (a rigid
    move of a component, whose intersection with the others would have to
    be re-computed), or the file written does not read back as the model
    (exit 3; no file is left)."""
