"""Parameter checks shared by the planners: one-line PlanningErrors that name the parameter."""

from __future__ import annotations

import math

from fleet.errors import PlanningError


def finite(name: str, value: float, bound: str = "") -> float:
    """value as a finite float, else PlanningError naming it (bound is only for the message)."""
    try:
        number = float(value)
    except (TypeError, ValueError) as err:
        raise PlanningError(f"{name}: expected a number, got {value!r}") from err
    if not math.isfinite(number):
        raise PlanningError(f"{name}: expected a finite number{' ' + bound if bound else ''}, got {number}")
    return number


def nonnegative(name: str, value: float, *, strict: bool = False) -> float:
    """value as a finite float that is > 0 (strict) or >= 0, else PlanningError."""
    bound = "> 0" if strict else ">= 0"
    number = finite(name, value, bound)
    if number < 0.0 or (strict and number == 0.0):
        raise PlanningError(f"{name}: expected {bound}, got {number}")
    return number
