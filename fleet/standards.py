"""The work-zone standards' numbers, each with the rule it comes from (shared/reference/WORKZONE.md).

Pure functions and tables, no I/O. Every function returns a :class:`Ruled` value: the number and
a one-line string naming its source, so that a layout can say where each of its numbers came
from. What the reference could not check stays configurable in the zone file (fleet.workzone).

US, MUTCD Part 6 (2009 numbering):
- Table 6C-4, merging taper: ``L = W S^2 / 60`` for S <= 40 mph, ``L = W S`` for S >= 45 mph
  (L, W in ft, S in mph); metric (2003 edition) ``L = W S^2 / 155`` for S <= 60 km/h,
  ``L = W S / 1.6`` for S >= 70 km/h (L, W in m, S in km/h).
  The tables skip 41-44 mph and 61-69 km/h. Here every speed above the low-speed limit (40 mph,
  60 km/h) takes the high-speed formula: at those speeds it gives the longer, conservative taper
  (W S > W S^2/60 whenever S < 60 mph; W S/1.6 > W S^2/155 whenever S < 96.9 km/h). The choice
  keeps each branch monotone in S and makes the jump happen at 40 mph (40 -> 40.01 mph: 320 ->
  480 ft at W = 12 ft) instead of at 45.
- Table 6C-3, taper multipliers: merging >= L, shifting >= L/2, shoulder >= L/3 (W = shoulder
  width); downstream taper 50-100 ft.
- Device spacing (quoted by a state DOT from the MUTCD): taper <= 1.0 S ft, tangent <= 2.0 S ft
  (S in mph). With a km/h speed the same rule is converted: S km/h = S/1.609344 mph.
- Table 6C-1, advance warning sign spacing A/B/C (ft).
- Table 6C-2, longitudinal buffer: the reference quotes the AASHTO stopping sight distances the
  table is built on (the MUTCD table itself was not seen), marked so in the rule string.

China, GB 5768.4-2017 section 4 and JTG H30-2015 4.0.6 (probable source):
- the six zones in order; speed limit steps of at most 20 km/h; a shoulder's upstream transition
  one third of the lane's; the JTG minimum longitudinal buffer by final speed limit.
- GB 5768.4 Tables 1-4 (zone lengths) were not available: fleet.workzone takes them from the
  zone file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from fleet.errors import PlanningError

__all__ = [
    "M_PER_FT",
    "KMH_PER_MPH",
    "Ruled",
    "TaperKind",
    "taper_length_ft",
    "taper_length_m",
    "taper_length",
    "whole_feet_up",
    "taper_spacing_max",
    "tangent_spacing_max",
    "DOWNSTREAM_TAPER_FT",
    "ADVANCE_WARNING_FT",
    "advance_warning",
    "BUFFER_FT",
    "buffer_length",
    "JTG_BUFFER_M",
    "jtg_buffer_m",
    "GB5768_ZONES",
    "MUTCD_ZONES",
    "speed_steps_kmh",
]

M_PER_FT = 0.3048
"""The international foot, exactly (1959)."""

KMH_PER_MPH = 1.609344
"""The international mile is 1609.344 m, exactly."""

TaperKind = Literal["merging", "shifting", "shoulder"]

#: Table 6C-3 multipliers of L
_TAPER_FACTOR: dict[str, tuple[float, str]] = {
    "merging": (1.0, "merging taper >= L"),
    "shifting": (0.5, "shifting taper >= L/2"),
    "shoulder": (1.0 / 3.0, "shoulder taper >= L/3"),
}


@dataclass(frozen=True, slots=True)
class Ruled:
    """A number and the rule it came from (``rule`` names the standard, table and formula)."""

    value: float
    rule: str


def _num(x: float) -> str:
    """A number for a rule string: integers without decimals, else 4 significant digits."""
    return f"{x:.0f}" if abs(x - round(x)) < 1e-9 else f"{x:.4g}"


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise PlanningError(f"{name}: expected a finite number > 0, got {value!r}")
    return v


def taper_length_ft(width_ft: float, speed_mph: float, kind: TaperKind = "merging") -> Ruled:
    """MUTCD Table 6C-4 (with Table 6C-3's multiplier): taper length in ft, unrounded.

    ``L = W S^2 / 60`` for S <= 40 mph, ``L = W S`` above (41-44 mph take this branch: module
    docstring); shifting x 1/2, shoulder x 1/3 (W = the shoulder width there).
    """
    W = _check_positive("width_ft", width_ft)
    S = _check_positive("speed_mph", speed_mph)
    factor, taper_rule = _TAPER_FACTOR[kind]
    if S <= 40.0:
        L = W * S * S / 60.0  # L = W S^2 / 60
        branch = "L = W S^2/60 for S <= 40 mph"
    else:
        L = W * S  # L = W S
        branch = "L = W S for S >= 45 mph"
        if S < 45.0:
            branch += " (41-44 mph, skipped by the table, take this branch: the longer taper)"
    rule = f"MUTCD Table 6C-4: {branch}, W = {_num(W)} ft, S = {_num(S)} mph"
    if kind != "merging":
        rule += f"; Table 6C-3: {taper_rule}"
    return Ruled(L * factor, rule)


def taper_length_m(width_m: float, speed_kmh: float, kind: TaperKind = "merging") -> Ruled:
    """MUTCD 2003 metric Table 6C-4: ``L = W S^2 / 155`` (S <= 60 km/h), ``W S / 1.6`` above (m)."""
    W = _check_positive("width_m", width_m)
    S = _check_positive("speed_kmh", speed_kmh)
    factor, taper_rule = _TAPER_FACTOR[kind]
    if S <= 60.0:
        L = W * S * S / 155.0  # L = W S^2 / 155
        branch = "L = W S^2/155 for S <= 60 km/h"
    else:
        L = W * S / 1.6  # L = W S / 1.6
        branch = "L = W S/1.6 for S >= 70 km/h"
        if S < 70.0:
            branch += " (61-69 km/h, skipped by the table, take this branch: the longer taper)"
    rule = f"MUTCD 2003 metric Table 6C-4: {branch}, W = {_num(W)} m, S = {_num(S)} km/h"
    if kind != "merging":
        rule += f"; Table 6C-3: {taper_rule}"
    return Ruled(L * factor, rule)


def taper_length(width_m: float, speed: float, unit: Literal["mph", "kmh"], kind: TaperKind) -> Ruled:
    """The taper length in metres: US formula (ft) for a mph speed, metric formula for km/h."""
    if unit == "mph":
        r = taper_length_ft(width_m / M_PER_FT, speed, kind)
        return Ruled(r.value * M_PER_FT, r.rule)
    return taper_length_m(width_m, speed, kind)


def whole_feet_up(length_ft: float) -> int:
    """A taper length as the published tables print it: rounded up to the whole foot (a taper
    is a minimum). California Table 6H-4 lists exactly these for W = 12 ft."""
    return math.ceil(length_ft - 1e-9)  # 245.00000000000003 ft is 245 ft, not 246


def _speed_mph(speed: float, unit: Literal["mph", "kmh"]) -> float:
    return speed if unit == "mph" else speed / KMH_PER_MPH


def _speed_text(speed: float, unit: Literal["mph", "kmh"]) -> str:
    if unit == "mph":
        return f"S = {_num(speed)} mph"
    return f"S = {_num(speed)} km/h = {_speed_mph(speed, unit):.4g} mph"


def taper_spacing_max(speed: float, unit: Literal["mph", "kmh"]) -> Ruled:
    """Largest device spacing in a taper, metres: 1.0 x S ft (S in mph)."""
    S = _speed_mph(_check_positive("speed", speed), unit)
    return Ruled(
        S * M_PER_FT,  # spacing <= 1.0 S ft
        f"MUTCD device spacing (quoted by a state DOT): taper <= 1.0 S ft, {_speed_text(speed, unit)}",
    )


def tangent_spacing_max(speed: float, unit: Literal["mph", "kmh"]) -> Ruled:
    """Largest device spacing along a tangent, metres: 2.0 x S ft (S in mph)."""
    S = _speed_mph(_check_positive("speed", speed), unit)
    return Ruled(
        2.0 * S * M_PER_FT,  # spacing <= 2.0 S ft
        f"MUTCD device spacing (quoted by a state DOT): tangent <= 2.0 S ft, {_speed_text(speed, unit)}",
    )


DOWNSTREAM_TAPER_FT = (50.0, 100.0)
"""MUTCD Table 6C-3: downstream taper 50-100 ft. The planner uses the 100 ft end by default (the
gentlest the standard allows for traffic re-entering the lane; it costs one or two cones more
than 50 ft)."""

ADVANCE_WARNING_FT: dict[str, tuple[float, float, float]] = {
    "urban-25": (100.0, 100.0, 100.0),
    "urban-40": (250.0, 250.0, 250.0),
    "urban": (350.0, 350.0, 350.0),
    "rural": (500.0, 500.0, 500.0),
    "freeway": (1000.0, 1500.0, 2640.0),
}
"""MUTCD Table 6C-1, sign spacing A/B/C in ft: urban <= 25 mph, urban 25-40, urban > 40, rural,
expressway/freeway (the reference's rows)."""

RoadType = Literal["urban", "rural", "freeway"]


def advance_warning(road_type: RoadType, speed: float, unit: Literal["mph", "kmh"]) -> tuple[Ruled, Ruled, Ruled]:
    """Distances A, B, C (metres) of MUTCD Table 6C-1. An urban road's row is picked by speed
    (<= 25 mph, <= 40 mph, above); ft are converted to m (the metric edition's own values were
    not checked)."""
    S = _speed_mph(_check_positive("speed", speed), unit)
    if road_type == "urban":
        row = "urban-25" if S <= 25.0 else "urban-40" if S <= 40.0 else "urban"
        label = {"urban-25": "urban, <= 25 mph", "urban-40": "urban, 25-40 mph", "urban": "urban, > 40 mph"}[row]
    else:
        row = road_type
        label = {"rural": "rural", "freeway": "expressway/freeway"}[road_type]
    out = []
    for name, ft in zip("ABC", ADVANCE_WARNING_FT[row]):
        out.append(Ruled(ft * M_PER_FT, f"MUTCD Table 6C-1 ({label}): {name} = {_num(ft)} ft"))
    return out[0], out[1], out[2]


BUFFER_FT: dict[int, float] = {
    20: 115.0, 25: 155.0, 30: 200.0, 35: 250.0, 40: 305.0, 45: 360.0,
    50: 425.0, 55: 495.0, 60: 570.0, 65: 645.0, 70: 730.0, 75: 820.0,
}
"""Longitudinal buffer by speed (mph -> ft): MUTCD Table 6C-2 as the AASHTO stopping sight
distances it is built on (WORKZONE.md; the MUTCD table itself was not seen)."""


def buffer_length(speed: float, unit: Literal["mph", "kmh"]) -> Ruled:
    """The longitudinal buffer (m). A speed between rows takes the next row up (the longer
    buffer); a km/h speed is converted to mph first. Outside 20-75 mph: PlanningError."""
    S = _speed_mph(_check_positive("speed", speed), unit)
    rows = sorted(BUFFER_FT)
    if S > rows[-1] + 1e-9:
        raise PlanningError(
            f"buffer: MUTCD Table 6C-2 stops at {rows[-1]} mph, {_speed_text(speed, unit)}; "
            "give standard.buffer_m"
        )
    row = next(r for r in rows if r >= S - 1e-9)
    note = "" if abs(row - S) < 1e-9 else f" (next row up from {S:.4g} mph)"
    ft = BUFFER_FT[row]
    return Ruled(
        ft * M_PER_FT,
        f"MUTCD Table 6C-2 as AASHTO stopping sight distance (table not seen): {row} mph -> {_num(ft)} ft{note}",
    )


JTG_BUFFER_M: dict[int, tuple[float, float]] = {
    80: (120.0, 150.0), 70: (100.0, 120.0), 60: (80.0, 100.0), 50: (60.0, 80.0),
    40: (50.0, 50.0), 30: (40.0, 40.0), 20: (40.0, 40.0),
}
"""JTG H30-2015 4.0.6 (probable source): minimum longitudinal buffer (m) by final speed limit
(km/h), for a downgrade <= 3 % and > 3 %."""


def jtg_buffer_m(final_kmh: float, steep: bool) -> Ruled:
    """The minimum longitudinal buffer (m) at the work zone's final speed limit; a speed between
    rows takes the next row up; below 20 km/h the 20 km/h row. Above 80 km/h: PlanningError."""
    S = _check_positive("final_kmh", final_kmh)
    rows = sorted(JTG_BUFFER_M)
    if S > rows[-1] + 1e-9:
        raise PlanningError(
            f"buffer: JTG H30-2015 4.0.6 stops at {rows[-1]} km/h, work speed {_num(S)} km/h; "
            "give standard.buffer_m"
        )
    row = next(r for r in rows if r >= S - 1e-9)
    value = JTG_BUFFER_M[row][1 if steep else 0]
    grade = "downgrade > 3 %" if steep else "downgrade <= 3 %"
    note = "" if abs(row - S) < 1e-9 else f" (next row up from {_num(S)} km/h)"
    return Ruled(
        value,
        f"JTG H30-2015 4.0.6 (probable source): minimum buffer at {row} km/h, {grade} -> {_num(value)} m{note}",
    )


MUTCD_ZONES = (
    "advance warning area",
    "transition area",
    "buffer space",
    "work space",
    "termination area",
)
"""MUTCD Part 6 zone order (advance warning -> transition -> activity area (buffer, work) ->
termination)."""

GB5768_ZONES = (
    "warning zone",
    "upstream transition zone",
    "buffer zone",
    "work zone",
    "downstream transition zone",
    "termination zone",
)
"""GB 5768.4-2017 section 4: the six zones in order."""


def speed_steps_kmh(from_kmh: float, to_kmh: float, max_step_kmh: float = 20.0) -> list[float]:
    """The speed limits posted from ``from_kmh`` down to ``to_kmh`` in steps of at most
    ``max_step_kmh`` (GB 5768.4-2017 section 4: at most 20 km/h), each a multiple of 10 km/h
    where possible: 120 -> 60 gives [100, 80, 60]. Empty when ``to_kmh >= from_kmh``."""
    a = _check_positive("from_kmh", from_kmh)
    b = _check_positive("to_kmh", to_kmh)
    step = _check_positive("max_step_kmh", max_step_kmh)
    out: list[float] = []
    v = a
    while v - b > 1e-9:
        n = math.ceil((v - b) / step - 1e-9)  # steps still needed
        nxt = max(b, v - step)
        rounded = math.ceil(nxt / 10.0 - 1e-9) * 10.0  # keep to multiples of 10 if that is no bigger step
        if n > 1 and rounded < v - 1e-9 and rounded >= b:
            nxt = rounded
        out.append(nxt)
        v = nxt
    return out
