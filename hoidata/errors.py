"""The package's exceptions. Every error vaic raises on purpose derives from VaicError.

Messages name the file, the field and what was expected, so that a user can fix the
input without reading a traceback.
"""

from __future__ import annotations

from pathlib import Path


class VaicError(Exception):
    """Base class of every error raised by vaic on bad input or configuration."""


def _where(path: str | Path | None, field: str | None) -> str:
    parts = []
    if path is not None:
        parts.append(str(path))
    if field is not None:
        parts.append(f"field '{field}'")
    return ": ".join(parts)


class InputError(VaicError):
    """Bad input: a file, a field of it and what was expected."""

    def __init__(self, message: str, *, path: str | Path | None = None, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.detail = message
        where = _where(path, field)
        super().__init__(f"{where}: {message}" if where else message)


class ClipError(InputError):
    """A human-object clip could not be read or failed validation."""


class MotionError(InputError):
    """A robot motion file could not be read or failed validation."""


class RobotError(InputError):
    """The robot model could not be loaded or lacks what is needed."""


class MeshError(InputError):
    """An object mesh is missing or unusable."""


class ConfigError(VaicError):
    """A configuration value is out of its valid range or names an unknown option."""


class OutputError(InputError):
    """An output file or folder cannot be written where asked."""


class TerrainError(InputError):
    """A terrain file (mesh or MJCF of static geometry) could not be read or used."""


class SolverError(VaicError):
    """A numerical failure of a solver: a linear system that is not positive definite."""
