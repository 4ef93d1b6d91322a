"""Errors raised by hev_ems.

Every error derives from :class:`HevEmsError`; the specific ones also subclass the builtin
exception they mean, so callers may catch either.
"""


class HevEmsError(Exception):
    """Base class of every error hev_ems raises on purpose."""


class ConfigError(HevEmsError, ValueError):
    """A parameter set is malformed: the message names the field, the value and the range."""


class CycleError(HevEmsError, ValueError):
    """A driving cycle cannot be read or is not physically meaningful."""


class InfeasibleError(HevEmsError, RuntimeError):
    """The problem as posed has no solution (e.g. the vehicle is too weak for the cycle)."""


class SolverError(HevEmsError, RuntimeError):
    """A solver failed in a way the algorithm cannot recover from."""


class OutputError(HevEmsError, OSError):
    """An output file or folder the user named cannot be created or written."""


class PlantCheckError(AssertionError):
    """An optimal result fails the plant check in strict mode (tests and benchmarks).

    Deliberately not a :class:`HevEmsError`: it marks a broken invariant, a bug, so that no
    handler for user errors (the CLI's one-line errors, the supervisor's fallbacks) hides it.
    """
