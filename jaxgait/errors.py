"""The exceptions jaxgait raises for user mistakes.

Every error a user can cause with a bad file, argument or data is one of these, so that
``except jaxgait.JaxgaitError`` catches them all, and each is also a ``ValueError`` or
``TypeError`` so that generic code keeps working (``ConvergenceError``, raised when a fit asked
to raise did not converge, is a ``RuntimeError``). Messages say what is wrong and where
(file, line, field, take) and, where it is obvious, what to change.
"""

from __future__ import annotations

__all__ = [
    "ConvergenceError",
    "ConvergenceWarning",
    "JaxgaitError",
    "ConfigurationError",
    "ShapeError",
    "BVHError",
    "DatabaseError",
    "ModelFileError",
    "SchemaVersionError",
    "TrainingDataError",
]


class JaxgaitError(Exception):
    """Base class of every jaxgait error."""


class ConfigurationError(JaxgaitError, ValueError):
    """An argument or option has a value jaxgait cannot use."""


class ShapeError(JaxgaitError, TypeError):
    """Arrays whose shapes do not fit together (raised at trace time)."""


class BVHError(JaxgaitError, ValueError):
    """A BVH file could not be read: the message names the file and the line."""

    def __init__(self, message: str, *, path: object = None, line: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f", line {line}"
            where += ": "
        super().__init__(where + message)
        self.path = path
        self.line = line


class DatabaseError(JaxgaitError, ValueError):
    """A gait database file is missing, damaged or not a jaxgait database."""


class ModelFileError(JaxgaitError, ValueError):
    """A model file is missing, damaged, or does not fit what it is used with."""


class SchemaVersionError(DatabaseError, ModelFileError):
    """An HDF5 file was written with a schema version this jaxgait cannot read."""


class TrainingDataError(JaxgaitError, ValueError):
    """Training data that cannot be used as it is (names the take)."""


class ConvergenceError(JaxgaitError, RuntimeError):
    """An optimiser (optimistix) did not reach its tolerance; the message says which fit."""


class ConvergenceWarning(UserWarning):
    """A fit whose optimiser did not converge returned its last iterate (see the message)."""
