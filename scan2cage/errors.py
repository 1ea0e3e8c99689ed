"""Exception types, one per kind of failure a user can act on.

Every message says what was found and what was expected; the CLI prints it
as one line on stderr and exits non-zero.
"""

__all__ = [
    "InvalidGeometry",
    "InvalidInput",
    "MissingTransform",
    "Scan2CageError",
    "SolverError",
    "UnsupportedMessage",
]


class Scan2CageError(Exception):
    """Base class of every error scan2cage raises on purpose."""


class InvalidInput(Scan2CageError):
    """A file, flag or value that cannot be used as given."""


class InvalidGeometry(InvalidInput):
    """A shape that is empty, non-finite, self-intersecting or not nested as required."""


class UnsupportedMessage(InvalidInput):
    """A log message whose type, encoding or layout scan2cage cannot read."""


class MissingTransform(InvalidInput):
    """No chain of transforms links two frames at the time asked for."""


class SolverError(Scan2CageError):
    """The caging solver could not produce a sound answer."""
