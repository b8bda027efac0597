"""Exceptions for problems a user can cause and fix.

Every error a crew can trigger (a bad file, too few receivers, degenerate geometry, a port
that vanished) is raised as a :class:`FieldCalError` subclass whose message says what is
wrong and whose ``hint`` says what to do about it. The GUI shows ``str(error)`` and the hint;
it never shows a traceback for these. Programming errors may raise anything else.
"""

from __future__ import annotations


class FieldCalError(Exception):
    """Base class of all user-facing errors.

    ``message`` states the problem in the user's terms; ``hint`` (optional) states the
    remedy. ``str(error)`` gives both, so a plain ``print`` is already readable.
    """

    def __init__(self, message: str, hint: str | None = None):
        self.message = message
        self.hint = hint
        super().__init__(message if hint is None else f"{message} {hint}")


class InputError(FieldCalError, ValueError):
    """Values of the wrong shape, type, unit or range (NaN, inf, negative times, ...)."""


class GeometryError(FieldCalError):
    """The geometry cannot determine the unknowns (collinear, coincident, too similar)."""


class TooFewObservationsError(FieldCalError):
    """Not enough usable observations to solve, e.g. fewer than 3 receivers visible."""


class ConvergenceError(FieldCalError):
    """An iterative solver did not converge to a trustworthy solution."""


class UnreachablePointError(FieldCalError):
    """A point lies outside what a transmitter's fans can ever sweep."""
