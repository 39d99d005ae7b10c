"""Exceptions raised by uupl.

Every error of the Rust core arrives as one of these. Those caused by bad input also
derive from :class:`ValueError`, so ``except ValueError`` works as usual.
"""

from __future__ import annotations


class UuplError(Exception):
    """Base class of every uupl error."""


class InvalidInputError(UuplError, ValueError):
    """An argument is invalid: NaN/inf, wrong shape, level outside 1..4, bad bounds..."""


class FormatError(InvalidInputError):
    """A serialized model cannot be read."""


class FormatVersionError(FormatError):
    """A serialized model has a format version this build does not read."""


class NotConvergedError(UuplError, RuntimeError):
    """Newton's method could not bring the Laplace mode within its tolerance.

    The call that raised changed nothing (the answers it tried to add are not recorded);
    raise the cap with ``model.fit(max_iterations=...)`` and add them again. Attributes
    ``iterations``, ``residual`` (the Newton decrement reached, in posterior standard
    deviations) and ``tolerance`` say how far it got.
    """

    iterations: int
    residual: float
    tolerance: float


class NumericalError(UuplError, ArithmeticError):
    """A numerical routine failed (e.g. a root could not be bracketed)."""


__all__ = [
    "FormatError",
    "FormatVersionError",
    "InvalidInputError",
    "NotConvergedError",
    "NumericalError",
    "UuplError",
]
