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
    """Newton's method on the Laplace mode hit its iteration cap.

    The answers are kept; call ``model.fit(max_iterations=...)`` to continue.
    Attributes ``iterations``, ``residual`` and ``tolerance`` say how far it got.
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
