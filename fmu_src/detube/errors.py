"""Errors raised by detube. Every one names the offending value and the limit it broke."""


class DetubeError(Exception):
    """Base class of every error detube raises on purpose."""


class ParameterError(DetubeError, ValueError):
    """A parameter is non-physical, not finite, or outside the range the solver is validated for."""


def check_finite(name, value):
    """Return ``float(value)``; raise ParameterError naming ``name`` if it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a number") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise ParameterError(f"{name} = {v} is not finite")
    return v


def check_range(name, value, lo=None, hi=None, lo_open=False, hi_open=False):
    """Return ``float(value)`` if it lies in the range; otherwise raise a ParameterError that names both."""
    v = check_finite(name, value)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        op = ">" if lo_open else ">="
        raise ParameterError(f"{name} = {v:g} is out of range: it must be {op} {lo:g}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        op = "<" if hi_open else "<="
        raise ParameterError(f"{name} = {v:g} is out of range: it must be {op} {hi:g}")
    return v


class SolverError(DetubeError, RuntimeError):
    """The solver could not find an equilibrium. ``value`` is the load it was asked for, ``limit`` what stopped it."""

    def __init__(self, message, value=None, limit=None):
        super().__init__(message)
        self.value = value
        self.limit = limit


class LimitExceeded(SolverError):
    """The requested load lies past a limit of the model (loss of tension, snap-through, breakdown, Gent limit).

    ``reason`` is one of ``loss_of_tension``, ``snap_through``, ``breakdown``, ``gent_limit``;
    ``limit`` is the load (normalised voltage or charge) at which that limit is reached, where known.
    """

    def __init__(self, message, reason, value=None, limit=None):
        super().__init__(message, value=value, limit=limit)
        self.reason = reason
